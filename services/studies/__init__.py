"""Studies (SPEC §14): sets of ordinary campaigns made from one base spec and axes."""
