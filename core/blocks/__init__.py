"""Blockwise training of one scene with consensus of the shared Gaussians (averaging, or ADMM) over
torch.distributed (DOGS)."""
