"""3D Gaussian splatting in PyTorch: projection, SH colour, tile rasterizer, trainer."""
