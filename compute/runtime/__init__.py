"""Backends and the device: the OpenCL runtime, the stages per backend, shared layouts, generated headers."""
