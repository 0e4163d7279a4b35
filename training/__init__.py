"""Pre-training of the default humanoid BFM: reward-free FB with a scripted-motion prior (uses model and sim)."""
