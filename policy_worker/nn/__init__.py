"""Torch building blocks of the diffusion policy (imported only by torch-side modules)."""
