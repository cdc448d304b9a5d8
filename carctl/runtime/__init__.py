"""The car's runtime: the per-scan step and the per-tick safety and control decisions, and
the asyncio loops that run them against devices."""
