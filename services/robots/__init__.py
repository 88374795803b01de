"""Uploaded robots (SPEC §16): stored per owner in the database, materialized for cefsim."""
