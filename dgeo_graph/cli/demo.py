"""``dgeo demo``: calibrate the shipped lab project both ways, run the lab bundle and the
aerial direct georeferencing with its calibration, and print a summary."""

from __future__ import annotations

import tempfile

from dgeo_graph.project import pipeline


def add_parser(sub):
    p = sub.add_parser("demo", help="calibrate the shipped lab project, run the lab bundle and the aerial georef, and print a summary")
    p.set_defaults(func=run)
    return p


def _verdict(quality: dict) -> str:
    """One line of a result's quality verdict (its reasons after it)."""
    from dgeo_graph.cli.command import render_error

    reasons = "".join(f"\n  {quality['status']}: {render_error(Exception(r))}" for r in quality["reasons"])
    return f"quality             {quality['status']}{reasons}"


def run(args) -> int:
    from dgeo_graph.estimate.quality import quality_json
    from dgeo_graph.project import bundle

    problem, true_e, runs = pipeline.demo()
    print(f"dgeo demo: the shipped lab calibration ({pipeline.demo_project_path()})")
    print("true misalignment [deg]  " + "  ".join(f"e_{a} = {v:+.4f}" for a, v in zip("xyz", true_e)))
    for result, err in runs:
        print()
        print(pipeline.summary(result, problem))
        print(_verdict(quality_json(result.quality)))
        print("error [deg]          " + "  ".join(f"e_{a} = {v:+.4f}" for a, v in zip("xyz", err)))
    lab, aerial = bundle.demo_projects()
    with tempfile.TemporaryDirectory(prefix="dgeo-demo-") as folder:
        run_b, run_g = bundle.demo(folder)
    print()
    print(f"the lab bundle: boresight and lever arm from image observations ({lab})")
    print(run_b.summary)
    print(_verdict(run_b.report["quality"]))
    truth = pipeline.read_truth(run_b.settings.truth) if run_b.settings.truth else None
    if truth is not None and "lever_arm_m" in truth:
        print(
            "truth               "
            + "  ".join(f"e_{a} = {v:+.4f}" for a, v in zip("xyz", truth["misalignment_deg"]))
            + "   "
            + "  ".join(f"l_{a} = {v:+.4f}" for a, v in zip("xyz", truth["lever_arm_m"]))
        )
    print()
    print(f"direct georeferencing of the aerial flight with the lab calibration alone ({aerial})")
    print(run_g.summary)
    print(_verdict(run_g.report["quality"]))
    return 0
