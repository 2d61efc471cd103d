"""The shipped policies and their evaluation records: package data (see mjx_landing.policy.inference.shipped_policy)."""
