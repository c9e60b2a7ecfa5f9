"""Every script the README cites runs after the README's set-up (issue #12, acceptance 9):
- each imports only what `bash tools/setup.sh demo` installs (the package's dependencies and
  the extras that set-up adds; not the [test] extra): `bench_pipeline.py` used to need
  scikit-learn, which only the test set-up had;
- each starts: `--help` exits 0 (the two without options are run for real below);
- the benchmarks with a quick mode run it and exit 0;
- make_paper_room_map.py, run in a copy of the tree, writes the shipped map byte for byte.
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import tomllib
from concurrent.futures import ThreadPoolExecutor
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CITED = sorted(set(re.findall(r"tools/([a-z_]+\.py)", (ROOT / "README.md").read_text())))
NO_OPTIONS = {"bench_pcms.py", "make_paper_room_map.py"}  # no argparse: `--help` would run them
QUICK = {  # the cheap real mode of a benchmark (a few CPU seconds each)
    "bench_pipeline.py": ["--seconds", "1", "--peer-frames", "1"],
    "bench_frontend.py": ["--seconds", "1", "--peer-frames", "1"],
    "bench_mapping.py": ["--steps", "20"],
    "bench_localization.py": ["--seconds", "2"],
    "bad_inputs.py": ["--list"],
    "mutate.py": ["--list"],
}


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT / "python"), OMP_NUM_THREADS="1",
                MPLBACKEND="Agg")


def _run(args: list[str], cwd: Path = ROOT, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=cwd,
                          env=_env(), timeout=timeout)


def _demo_distributions() -> set[str]:
    """Distributions `setup.sh demo` installs: the dependencies, the extras setup.sh names for
    demo, and everything they require."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    setup = (ROOT / "tools/setup.sh").read_text()
    extras = re.search(r'local extras="\[([a-z,]+)\]"', setup)
    assert extras, "tools/setup.sh no longer names the demo extras as expected"
    reqs = list(project["dependencies"])
    for e in extras.group(1).split(","):
        reqs += project["optional-dependencies"][e]
    norm = lambda n: re.sub(r"[-_.]+", "-", n).lower()  # noqa: E731
    seen: set[str] = set()
    todo = [norm(re.split(r"[<>=!~\[; ]", r, maxsplit=1)[0]) for r in reqs]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        try:
            sub = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue
        todo += [norm(re.split(r"[<>=!~\[; ]", r, maxsplit=1)[0]) for r in sub
                 if "extra ==" not in r]
    return seen


def _imports(path: Path) -> set[str]:
    """Top-level modules a tool imports, also in the child scripts it holds as strings."""
    text = path.read_text()
    tree = ast.parse(text)
    stmt = (r"^\s*(?:from\s+([A-Za-z_]\w*)[\w.]*\s+import\s"
            r"|import\s+([A-Za-z_]\w*)[\w.]*\s*(?:,|$| as ))")
    out = {m.group(1) or m.group(2) for m in re.finditer(stmt, text, re.MULTILINE)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_the_readme_cites_tools_that_exist() -> None:
    assert len(CITED) >= 20
    missing = [t for t in CITED if not (ROOT / "tools" / t).is_file()]
    assert not missing, missing


def test_cited_tools_import_only_what_the_demo_setup_installs() -> None:
    allowed = _demo_distributions()
    module_dists = metadata.packages_distributions()
    local = {p.stem for d in ("tools", "tests/python") for p in (ROOT / d).glob("*.py")}
    local |= {"soundmap"}
    bad = []
    for tool in CITED:
        for mod in sorted(_imports(ROOT / "tools" / tool)):
            if mod in sys.stdlib_module_names or mod in local or mod == "__future__":
                continue
            dists = {re.sub(r"[-_.]+", "-", d).lower() for d in module_dists.get(mod, [])}
            if not dists & allowed:
                bad.append(f"{tool} imports {mod} ({', '.join(sorted(dists)) or 'not installed'}"
                           ") which `setup.sh demo` does not install")
    assert not bad, "\n".join(bad)


def test_cited_tools_start_and_quick_modes_run() -> None:
    jobs = [(t, ["--help"]) for t in CITED if t not in NO_OPTIONS]
    jobs += [(t, args) for t, args in QUICK.items()]

    def one(job: tuple[str, list[str]]) -> str | None:
        tool, args = job
        p = _run([str(ROOT / "tools" / tool), *args])
        if p.returncode != 0:
            return f"{tool} {' '.join(args)}: exit {p.returncode}: {p.stderr.strip()[-400:]}"
        if args == ["--help"] and "usage" not in p.stdout:
            return f"{tool} --help printed no usage"
        return None

    with ThreadPoolExecutor(2) as ex:
        errors = [e for e in ex.map(one, jobs) if e]
    assert not errors, "\n".join(errors)


def test_tools_without_options_import() -> None:
    """bench_pcms.py has no quick mode (it trains on the whole library): its module loads and
    has its main; make_paper_room_map.py is run for real below."""
    p = _run(["-c", "import sys; sys.path.insert(0, 'tools'); import bench_pcms; "
                    "assert callable(bench_pcms.main)"])
    assert p.returncode == 0, p.stderr


@pytest.mark.parametrize("name", ["paper_room.yaml", "paper_room.pgm"])
def test_make_paper_room_map_writes_the_shipped_map(tmp_path: Path, name: str) -> None:
    tree = tmp_path / "tree"
    (tree / "tools").mkdir(parents=True)
    shutil.copy(ROOT / "tools/make_paper_room_map.py", tree / "tools")
    (tree / "python/soundmap/data/maps").mkdir(parents=True)
    p = _run([str(tree / "tools/make_paper_room_map.py")], cwd=tree)
    assert p.returncode == 0, p.stderr
    written = list(tree.rglob(name))
    assert len(written) == 1, f"{name} not written under the copy: {p.stdout}"
    assert written[0].read_bytes() == (ROOT / "python/soundmap/data/maps" / name).read_bytes()


def test_bench_high_band_quick_mode_measures() -> None:
    """bench_high_band.py's cheapest real run (one free-field scene, the tone alone: no library
    clip is read). The paper band holds none of a 3.2 kHz tone's energy, so it must find it in
    no frame; without whitening the high band must find it (a tool that mis-scored azimuths or
    frames would fail one of the two)."""
    p = _run([str(ROOT / "tools/bench_high_band.py"), "--seeds", "1", "--seconds", "1.5",
              "--others", "0", "--targets", "tone", "--conditions", "free field"])
    assert p.returncode == 0, p.stderr
    found = {m.group(1).strip(): float(m.group(2)) for m in re.finditer(
        r"^free field\s+(.+?)\s{2,}\d+\s+([\d.]+)\s", p.stdout, re.MULTILINE)}
    assert found["paper 700-3000 Hz, 6 bands"] == 0.0, p.stdout
    assert found["high, whitening 0"] >= 80.0, p.stdout


def test_bench_relative_level_scores_the_spectrum_told_the_count() -> None:
    """bench_relative_level.py's cheapest run (one 0.3-s scene per level, separation and RT):
    the spectrum told the true count returns two peaks per frame, so it must find the weaker
    source at 0 dB in most frames and at least as often as MLF (which also must find it at times),
    and find the stronger one nearly always at -18 dB (a mis-scored azimuth fails these)."""
    p = _run([str(ROOT / "tools/bench_relative_level.py"), "--seeds", "1", "--seconds", "0.3"])
    assert p.returncode == 0, p.stderr
    rows = {float(m.group(1)): [float(v) for v in m.groups()[1:]] for m in re.finditer(
        r"^\s+(-?\d+) dB\s+\d+\s+([\d.]+)%\s+([\d.]+)%\s+([\d.]+)%\s+([\d.]+) /\s+([\d.]+) /"
        r"\s+([\d.]+) %", p.stdout, re.MULTILINE)}
    assert set(rows) == {0.0, -6.0, -12.0, -18.0}, p.stdout
    weak, _, _, told_weak, _, _ = rows[0.0]
    assert told_weak >= 80.0 and told_weak >= weak > 0.0, p.stdout
    assert rows[-18.0][4] >= 90.0, p.stdout
