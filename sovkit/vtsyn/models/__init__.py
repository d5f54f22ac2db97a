"""The networks: 1D VAE, 1D U-Net denoiser, image condition encoder, shared layers, the DDPM process."""
