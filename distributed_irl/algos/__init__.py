"""Learning algorithms as pure functions and small classes; nothing here imports ray."""
