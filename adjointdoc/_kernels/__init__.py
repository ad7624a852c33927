"""Compiled kernels: plain arrays in, preallocated outputs, no validation."""
