"""Fast mode vs protocol mode on the same track: lap times should agree within 3 %.

Runs `carctl sim --headless [--protocol] --laps N --json` for both couplings and prints
the lap times and their relative difference. Protocol mode runs in real time (about 21 s
a lap on the seed track), so keep N small.

    .venv/bin/python bench/protocol_laps.py --laps 3 --driver wf5
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys


def run(protocol: bool, laps: int, driver: str, seed: int) -> dict[str, object]:
    cmd = [
        sys.executable,
        "-m",
        "carctl",
        "sim",
        "--headless",
        "--laps",
        str(laps),
        "--driver",
        driver,
        "--seed",
        str(seed),
        "--json",
    ]
    if protocol:
        cmd.append("--protocol")
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    result: dict[str, object] = json.loads(out.strip().splitlines()[-1])
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--laps", type=int, default=3)
    parser.add_argument("--driver", default="wf5")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    fast = run(False, args.laps, args.driver, args.seed)
    real = run(True, args.laps, args.driver, args.seed)
    f_laps = [float(x) for x in fast["laps"]]  # type: ignore[attr-defined]
    r_laps = [float(x) for x in real["laps"]]  # type: ignore[attr-defined]
    for name, r, laps in (("fast mode    ", fast, f_laps), ("protocol mode", real, r_laps)):
        trips = r["safety_trips"]
        print(f"{name} laps {laps} crashes {r['crashes']} safety trips {trips}")
    if f_laps and r_laps:
        fa, ra = sum(f_laps) / len(f_laps), sum(r_laps) / len(r_laps)
        print(
            f"average lap: fast {fa:.3f} s, protocol {ra:.3f} s, "
            f"difference {100 * (ra - fa) / fa:+.2f} %"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
