"""Shading: the sun, SH environment light, BRDF lobes and per-pixel radiance."""
