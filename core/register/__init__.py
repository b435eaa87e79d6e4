"""Registration of two Gaussian fields trained in different frames: ``target_from_source``.

``field``   a Gaussian field to what registration consumes (cleaned Gaussians, a density /
            colour grid, surface points) — ``grid`` holds the density kernel;
``rigid``   weighted Procrustes (Kabsch / Umeyama) and transform errors;
``fpfh``    normals and Fast Point Feature Histograms (Rusu et al., ICRA 2009);
``ransac``  feature-matching RANSAC over correspondences;
``icp``     point-to-plane ICP (and point-to-point with scale);
``pipeline`` the ``python -m core register`` command.
Everything here is numpy/scipy (numba for the grid); nothing imports bpy.
"""
