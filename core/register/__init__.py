"""Registration of two Gaussian fields trained in different frames: ``target_from_source``.

``field``     a Gaussian field to what registration consumes (cleaned Gaussians, surface
              points); ``grid`` samples it as density / colour voxels;
``rigid``     weighted Procrustes (Kabsch / Umeyama) and transform errors;
``fpfh``      normals and Fast Point Feature Histograms (Rusu et al., ICRA 2009);
``ransac``    feature-matching RANSAC over correspondences;
``icp``       point-to-plane ICP (and point-to-point with scale);
``classical`` FPFH + colour, RANSAC judged on the whole surface, ICP;
``learned``   an attention matcher over the same points (``train_model`` trains it);
``carve``, ``merge``  putting two registered fields together;
``pipeline``  the ``python -m core register`` command.
numpy/scipy throughout (numba for the grid); torch only in ``learned``, ``train_model``
and ``carve``. Nothing imports bpy; ``merge`` (numpy) is what the add-on loads.
"""
