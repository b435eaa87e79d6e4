"""Final bundle adjustments: robust (Cauchy reprojection loss), and with position priors
(GPS or surveyed camera centres).

A model merged from clusters is triangulated at poses that disagree by a fraction of a
degree, so its tracks hold observations a few pixels off that no filter has removed; under
a squared loss they pull every camera. On the 300-photo aerial benchmark the Cauchy loss
(scale 1 px) brings adaptive's median rotation error from 0.092 to 0.051 degrees, and a
squared loss in the prior adjustment that follows took it back from 0.063 to 0.117.

Each registered image with a prior adds a residual ‖C_i − p_i‖ / σ on its camera centre
C_i to the reprojection terms (pycolmap's pose-prior bundle adjuster, which also aligns
the model to the priors first). The prior term has a Cauchy loss, so a few wrong priors
(a GPS jump) do not pull the model: measured on pycolmap's synthetic scene with one prior
5 units off, the median centre error is 0.004 with the Cauchy loss and 0.39 without.
"""

from __future__ import annotations

import numpy as np


ROBUST_ITERATIONS = 15  # from merged clusters' poses the Cauchy BA settles in about 10; 100 more gain < 0.001 deg


def robust_options(iterations: int = ROBUST_ITERATIONS):
    """pycolmap BundleAdjustmentOptions: Cauchy loss of scale 1 px, at most ``iterations``."""
    import pycolmap

    options = pycolmap.BundleAdjustmentOptions()
    options.print_summary = False
    options.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    options.ceres.loss_function_scale = 1.0
    options.ceres.solver_options.max_num_iterations = iterations
    return options


def robust_bundle_adjustment(rec, iterations: int = ROBUST_ITERATIONS) -> None:
    """Bundle adjustment of poses, intrinsics and points of ``rec``, in place, under a Cauchy loss."""
    import pycolmap

    from .logs import log_flags_kept

    with log_flags_kept():  # pycolmap's bundle_adjustment turns glog's alsologtostderr on
        pycolmap.bundle_adjustment(rec, robust_options(iterations))


def prior_bundle_adjustment(rec, priors: dict[str, np.ndarray], sigma: float) -> dict:
    """Refine ``rec`` (pycolmap Reconstruction) in place with position priors of standard
    deviation ``sigma`` (priors' units). Returns statistics for the report."""
    import pycolmap

    pose_priors = [_pose_prior(im, priors[im.name], sigma) for im in rec.images.values()
                   if im.has_pose and im.name in priors]
    if len(pose_priors) < 3:
        return {"images_with_priors": len(pose_priors), "applied": False}
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        config.add_image(image_id)
    options = robust_options()
    prior_options = pycolmap.PosePriorBundleAdjustmentOptions()
    prior_options.ceres.prior_position_loss_function_type = pycolmap.LossFunctionType.CAUCHY
    adjuster = pycolmap.create_pose_prior_bundle_adjuster(options, prior_options, config, pose_priors, rec)
    summary = adjuster.solve()
    residuals = prior_residuals(rec, priors)
    return {"images_with_priors": len(pose_priors), "applied": True,
            "termination": summary.termination_type.name, "max_iterations": ROBUST_ITERATIONS,
            "usable": summary.is_solution_usable(),
            "prior_residual_median": float(np.median(residuals)), "prior_residual_max": float(np.max(residuals))}


def _pose_prior(image, position: np.ndarray, sigma: float):
    import pycolmap

    prior = pycolmap.PosePrior()
    prior.corr_data_id = image.data_id
    prior.position = np.asarray(position, dtype=np.float64)
    prior.position_covariance = np.eye(3) * sigma**2
    prior.coordinate_system = pycolmap.PosePriorCoordinateSystem.CARTESIAN
    return prior


def prior_residuals(rec, priors: dict[str, np.ndarray]) -> np.ndarray:
    """Distances between registered camera centres and their priors, ``[P]``."""
    out = [np.linalg.norm(im.projection_center() - priors[im.name]) for im in rec.images.values()
           if im.has_pose and im.name in priors]
    return np.array(out)
