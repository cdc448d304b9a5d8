"""The look shared by every offline HTML report (runs, tuning, system identification), so
they read as one family and a change of style is made once."""

from __future__ import annotations

BASE_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:960px;color:#222}
h1{font-size:1.5em}h2{margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.5em 0}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}th{background:#f4f4f4}
td.name,th.name{text-align:left}
svg.plot{display:block;margin:.8em 0;font-size:11px;background:#fff}
svg .title{font-size:13px;font-weight:600}svg .frame{fill:none;stroke:#888}
svg .grid{stroke:#e4e4e4}svg text{fill:#333}
.note{color:#666;font-size:.9em}
"""
