"""The paper's multi-input integral servo (equations 1-8)."""
