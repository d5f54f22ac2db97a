"""Message definitions and codecs for every topic."""
