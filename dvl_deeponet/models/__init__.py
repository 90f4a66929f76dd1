"""Estimators: every one maps a batch (the batch contract of docs/design.md) to velocity v_hat (B, 3)."""
