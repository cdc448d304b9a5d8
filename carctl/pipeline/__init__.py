"""Per-scan driving stages: pure, synchronous numpy code with no I/O and no asyncio."""
