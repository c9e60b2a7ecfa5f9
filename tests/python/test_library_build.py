"""The sound library is built in a temporary sibling and swapped into place, one builder at a
time: concurrent callers (test workers, a second `data prepare`) never see half a library, and
nothing the build did not write is deleted."""

from __future__ import annotations

import json
import threading

from soundmap import library


def test_concurrent_builds_swap_a_whole_library_in_and_keep_other_files(tmp_path):
    root = tmp_path / "lib"
    root.mkdir()
    (root / "notes.txt").write_text("mine")  # not the library's: must survive
    results: list[dict] = []
    threads = [threading.Thread(target=lambda: results.append(
        library.prepare(root, verbose=False))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(results) == 2 and results[0]["clips"] == results[1]["clips"]
    assert library.is_prepared(root)
    assert (root / "notes.txt").read_text() == "mine"
    # no build or old folder left beside it
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock")) == ["lib"]
    before = json.loads((root / "manifest.json").read_text())
    again = library.prepare(root, force=True, verbose=False)
    assert again["clips"] == before["clips"] and library.is_prepared(root)
    assert (root / "notes.txt").read_text() == "mine"
