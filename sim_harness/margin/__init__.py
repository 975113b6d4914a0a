"""Endurance margin study (Quilici et al. 2026, Table 4): ``powerctl margin``."""
