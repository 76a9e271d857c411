"""Horizons: exact hull sweeps and SN08 marching, the far field, height pyramids, visibility from horizons."""
