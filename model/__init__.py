"""The CarLLaVA-style model, its dataset reader, the trainer and the learned agent (issues 8 and 9)."""
