"""Simulated execution of a trajectory table: closed-loop tracking of every valid row.

    python benchmarks/tracking.py TABLE.parquet [--controller computed-torque|pd-ff]
        [--interpolation stream|cubic|quintic|constant-acceleration] [--integrator rk4|euler] [--dt 1e-3]
        [--kp K] [--kd K] [--hold S] [--controller-payload KG] [--tolerance RAD] [--worst N] [--limit N]

Each `success == True` row of a SPEC section 5 table is tracked on the Panda carrying its own
payload_kg (Pinocchio ABA forward dynamics, Gaz friction, torques clipped at TAU_MAX; see
`pipeline/simulate.py`).  Prints one JSON object: how many rows were tracked, the fraction whose
commanded torque never saturated, median/max joint and TCP errors, the rows not tracked within
`--tolerance`, and the worst rows.  A valid row that cannot be tracked is a finding.
"""

from __future__ import annotations

import argparse
import json

from pipeline.simulate import CONTROLLERS, INTERPOLATIONS, track_table


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("table")
    ap.add_argument("--controller", choices=list(CONTROLLERS), default="computed-torque")
    ap.add_argument("--interpolation", choices=list(INTERPOLATIONS), default="stream",
                    help="reference the controller follows (default: the SPEC 8 1 kHz stream)")
    ap.add_argument("--integrator", choices=["rk4", "euler"], default="rk4")
    ap.add_argument("--dt", type=float, default=1e-3, help="control period and integration step (s)")
    ap.add_argument("--kp", type=float, help="scalar Kp (default: see pipeline/simulate.py)")
    ap.add_argument("--kd", type=float, help="scalar Kd")
    ap.add_argument("--hold", type=float, default=0.0, help="keep regulating at the goal this long (s)")
    ap.add_argument("--controller-payload", type=float,
                    help="payload the controller's model assumes (default: the row's payload_kg)")
    ap.add_argument("--tolerance", type=float, default=1e-2, help="max joint error counted as tracked (rad)")
    ap.add_argument("--worst", type=int, default=5)
    ap.add_argument("--limit", type=int, help="only the first N valid rows")
    args = ap.parse_args(argv)
    report = track_table(
        args.table, controller=args.controller, worst=args.worst, tolerance_rad=args.tolerance, limit=args.limit,
        dt=args.dt, kp=args.kp, kd=args.kd, interpolation=args.interpolation, integrator=args.integrator,
        hold_s=args.hold, controller_payload_kg=args.controller_payload,
    )
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
