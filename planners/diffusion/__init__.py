"""Diffusion parts shared by both planners: network, schedule, samplers, decoder, training loop."""
