//! TD3 over latent chunks (issue 5).
