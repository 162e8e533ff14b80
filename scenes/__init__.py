"""The paper's experiments as runnable scenes."""
