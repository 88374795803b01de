"""Content-keyed artifacts (motion sets, images, Phase 1 results, environments, plans)."""
