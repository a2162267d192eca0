//! diffusion: DDPM/DDIM schedulers, the conditional 1-D U-Net of Diffusion Policy and the
//! DiffusionPolicy trainer. Nothing is built here yet: it arrives with the diffusion issue.
