"""Pipeline stages: pure functions of typed config and arrays (I/O lives in io/ and cli)."""
