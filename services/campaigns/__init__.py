"""Campaigns: their rows, shards and bundle files, and the service functions on them."""
