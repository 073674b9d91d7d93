"""Payload-conditioned trajectory diffusion: encodings, 1D temporal U-Net, data, sampling."""
