"""The bad-input table (issue #12): tools/bad_inputs.py's cases, each through the CLI: refused
with exit 1 and one line naming what to fix, accepted, or warned, as the case says; never a
traceback or an exit 0 on garbage. One test per input kind (so that `pytest -n` spreads the
table over the cores), all on one base folder per test process; each case runs in a fresh copy
of it, so no case and no kind depends on another's order."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))

from bad_inputs import all_cases, make_base, run_case  # noqa: E402

KINDS = {"poses", "odometry", "scans", "array", "audio", "truth", "config", "models", "flags",
         "map", "evaluate", "detections", "localize", "scenario", "robot map", "robot plan",
         "pcms identify", "bag", "map poses"}
# the table, made once per test process (0.5 s each time); a case's make() only writes the case
# folder it is given, so the cases are shared by the tests
CASES = all_cases()


def test_the_table_covers_every_input_kind():
    cases = all_cases()  # a fresh table: the one the tests share is the same
    assert [(c.kind, c.name, c.expect) for c in cases] == [(c.kind, c.name, c.expect)
                                                           for c in CASES]
    assert len(cases) >= 400
    assert {c.kind for c in cases} >= KINDS
    assert len({(c.kind, c.name) for c in cases}) == len(cases)  # each case is one kind's


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """tools/bad_inputs.py's valid run folder (run_table makes the same one)."""
    d = tmp_path_factory.mktemp("bad-inputs") / "base"
    make_base(d)
    return d


# every kind the table has (a kind added to tools/bad_inputs.py gets its test without an edit)
@pytest.mark.parametrize("kind", sorted({c.kind for c in CASES} | KINDS))
def test_every_bad_input_gets_its_message(kind, base, tmp_path):
    cases = [c for c in CASES if c.kind == kind]
    assert cases, kind
    results = [run_case(c, base, tmp_path) for c in cases]
    wrong = [f"{r.case.kind}: {r.case.name}: {r.verdict()}: "
             f"{(r.traceback or r.stderr).strip().splitlines()[-1:]}" for r in results
             if not r.ok]
    assert not wrong, "\n".join(wrong)
    # The refusals name a file or a flag, in one line.
    for r in results:
        if r.case.expect == "error":
            line = next(x for x in r.stderr.splitlines() if "error" in x)
            assert line.startswith("soundmap ") and len(line) > 30, line
