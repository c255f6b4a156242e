"""State models behind one protocol."""
