"""The edges: Zarr shards, JSON manifests, scene files."""
