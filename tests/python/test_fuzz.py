"""A seeded, bounded slice of tools/fuzz.py (issue #12, acceptance 3): 40 mutated inputs for
each reader the CLI uses, round-robin (about 30 s on 2 idle cores), each call in a worker
process under a 2-GB address-space limit. Every case must end in acceptance or the project's
error: no other exception, no crash, no hang (30 s per case). The same cases every run."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))

import fuzz  # noqa: E402

PER_READER = 40
SEED = 12  # fixed: tools/fuzz.py --seed 12 --cases 840 runs the same cases


def test_fuzz_slice_over_every_reader(tmp_path: Path) -> None:
    seeds = fuzz.prepare_seeds(tmp_path / "seeds")
    stats = fuzz.run_fuzz(fuzz.READERS, cases=PER_READER * len(fuzz.READERS), seconds=None,
                          seed=SEED, jobs=2, timeout=30.0, memory_gb=2.0, seeds=seeds,
                          work=tmp_path / "work")
    print()
    print(stats.table())
    # every reader got its cases; some were accepted, some refused (the mutations are neither
    # all harmless nor all rejected at the first byte)
    assert {n: sum(c.values()) for n, c in stats.counts.items()} == {
        r.name: PER_READER for r in fuzz.READERS}
    assert stats.total("ok") > 0 and stats.total("error") > stats.total() / 2
    findings = [f"{f.reader} case {f.index}: {f.outcome} {f.etype} at {f.where} ({f.how})"
                for f in stats.findings]
    assert not findings, (f"{len(findings)} findings (replay with tools/fuzz.py --seed {SEED} "
                          "--replay READER:INDEX):\n" + "\n".join(findings[:30]))
