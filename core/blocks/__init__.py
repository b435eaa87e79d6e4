"""Blockwise training of one scene with ADMM consensus over torch.distributed (DOGS)."""
