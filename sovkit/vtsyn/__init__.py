"""vtSyn: the slim trainer (torch is imported only by its modules, never by the core)."""
