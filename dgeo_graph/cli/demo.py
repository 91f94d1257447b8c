"""``dgeo demo``: calibrate the shipped lab project both ways and print a summary."""

from __future__ import annotations

from dgeo_graph.project import pipeline


def add_parser(sub):
    p = sub.add_parser("demo", help="calibrate the shipped lab project and print a summary")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    problem, true_e, runs = pipeline.demo()
    print(f"dgeo demo: the shipped lab calibration ({pipeline.demo_project_path()})")
    print("true misalignment [deg]  " + "  ".join(f"e_{a} = {v:+.4f}" for a, v in zip("xyz", true_e)))
    for result, err in runs:
        print()
        print(pipeline.summary(result, problem))
        print("error [deg]          " + "  ".join(f"e_{a} = {v:+.4f}" for a, v in zip("xyz", err)))
    return 0
