"""API keys (the table exists now; issuing and checking keys is the security issue's work)."""
