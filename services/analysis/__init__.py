"""Offline analysis of trial logs: load, metrics, Table 2, statistics and figures."""
