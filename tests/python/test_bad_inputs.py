"""The bad-input table (issue #12): tools/bad_inputs.py's cases, each through the CLI: refused
with exit 1 and one line naming what to fix, accepted, or warned, as the case says; never a
traceback or an exit 0 on garbage."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))

from bad_inputs import all_cases, run_table  # noqa: E402


def test_every_bad_input_gets_its_message():
    cases = all_cases()
    assert len(cases) >= 400
    assert {c.kind for c in cases} >= {"poses", "odometry", "scans", "array", "audio", "truth",
                                       "config", "models", "flags", "map", "evaluate",
                                       "detections", "localize", "scenario", "robot map",
                                       "robot plan", "pcms identify", "bag", "map poses"}
    results = run_table(cases)
    wrong = [f"{r.case.kind}: {r.case.name}: {r.verdict()}: "
             f"{(r.traceback or r.stderr).strip().splitlines()[-1:]}" for r in results
             if not r.ok]
    assert not wrong, "\n".join(wrong)
    # The refusals name a file or a flag, in one line.
    for r in results:
        if r.case.expect == "error":
            line = next(x for x in r.stderr.splitlines() if "error" in x)
            assert line.startswith("soundmap ") and len(line) > 30, line
