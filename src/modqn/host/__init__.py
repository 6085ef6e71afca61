"""The host side: run folders, checkpoints, the lock, and the loop for Gymnasium environments."""
