"""Output folders that never lose what soundmap did not write (issue #12).

Every command with ``--out DIR`` follows one rule:

* The command writes into a fresh hidden staging folder next to DIR
  (``.DIRNAME.soundmap-XXXX`` in DIR's parent) and moves its files into DIR only when everything
  succeeded. On an error or Ctrl-C the staging folder is removed, DIR is left as it was, and the
  parent folders the command created for DIR (and that stayed empty) are removed again.
* DIR must be new or empty. A non-empty DIR is refused unless ``--force`` is given; ``--force``
  replaces only soundmap's own files in DIR: the files this command writes (same names) and the
  files a previous soundmap command listed in DIR's manifest (:data:`MANIFEST`); every other
  entry of DIR is kept. Sub-folders are merged file by file by the same rule.
* An input of the command is never replaced: when an input resolves to a file the command would
  write, the command is refused before it processes anything (and a previous output that is an
  input now is kept, not removed).
* DIR and its files get the usual permissions (0o777 / 0o666 minus the umask).

Use :class:`OutputFolder` as a context manager around the whole command::

    with OutputFolder(args.out, force=args.force, inputs=[args.poses],
                      will_write=["map.json"], command="soundmap run") as tmp:
        ...  # write every output file under tmp

Every refusal is an :class:`soundmap.errors.InputError` (the CLI prints it as one line).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path, PurePosixPath
from types import TracebackType

from soundmap.errors import InputError

#: The manifest a command leaves in its output folder: which files soundmap wrote there.
MANIFEST = ".soundmap-output.json"

#: One line for each command's --help.
RULE = ("DIR must be new or empty; --force replaces only soundmap's own files in it (the ones "
        "this command writes and the ones listed in DIR/" + MANIFEST + ") and keeps the rest")


def add_output_arguments(parser: argparse.ArgumentParser, *, default: Path | None = None,
                         help: str | None = None) -> None:
    """Add ``--out DIR`` (required unless ``default``) and ``--force`` with the rule's help."""
    parser.add_argument("--out", type=Path, metavar="DIR", required=default is None,
                        default=default, help=help or f"output folder; {RULE}")
    parser.add_argument("--force", action="store_true",
                        help="write into a non-empty DIR, replacing only soundmap's own output "
                        "files there (every other file is kept)")


def map_inputs(map_arg: str | Path | None) -> list[Path]:
    """The files behind a ``--map`` argument: the map_server YAML and its image (best effort;
    the map loader reports broken maps later with its own message)."""
    if map_arg is None:
        return []
    try:
        from soundmap.robot.maps import map_path

        yaml_path = map_path(map_arg)
    except InputError:
        return []
    files = [yaml_path]
    try:
        import yaml

        data = yaml.safe_load(yaml_path.read_text())
        image = Path(data["image"])
        files.append(image if image.is_absolute() else yaml_path.parent / image)
    except Exception:  # best effort: load_map reports a broken map with its own message
        pass
    return files


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _relative(name: str) -> str | None:
    """``name`` as a clean relative POSIX path, or None if it is absolute or leaves the folder."""
    p = PurePosixPath(str(name).replace(os.sep, "/"))
    if p.is_absolute() or not p.parts or any(part in ("", ".", "..") for part in p.parts):
        return None
    return p.as_posix()


def read_manifest(folder: Path) -> dict[str, str | None]:
    """Files a previous soundmap command wrote in ``folder`` (relative path -> sha256 or None);
    empty when there is no readable manifest."""
    try:
        data = json.loads((Path(folder) / MANIFEST).read_text())
    except (OSError, ValueError, RecursionError):
        return {}
    if not isinstance(data, dict) or not isinstance(data.get("files"), list):
        return {}
    sums = data.get("sha256") if isinstance(data.get("sha256"), dict) else {}
    out: dict[str, str | None] = {}
    for name in data["files"]:
        rel = _relative(name) if isinstance(name, str) else None
        if rel is not None and rel != MANIFEST:
            digest = sums.get(name)
            out[rel] = digest if isinstance(digest, str) else None
    return out


def add_to_manifest(folder: str | Path, rel: str) -> None:
    """Record a file that a later soundmap command wrote into an existing output folder (such as
    ``soundmap evaluate``'s metrics.json), so a later ``--force`` knows it is soundmap's. A folder
    without a readable manifest is left as it is."""
    p = Path(folder) / MANIFEST
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError, RecursionError):
        return
    if not isinstance(data, dict) or not isinstance(data.get("files"), list):
        return
    if rel not in data["files"]:
        data["files"].append(rel)
    if not isinstance(data.get("sha256"), dict):
        data["sha256"] = {}
    data["sha256"][rel] = _sha256(Path(folder) / rel)
    tmp = p.with_name(p.name + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, p)


def _listing(folder: Path) -> list[str]:
    """The folder's entries, hidden ones (such as the manifest) last."""
    return sorted(os.listdir(folder), key=lambda name: (name.startswith("."), name))


def _describe(entries: list[str], limit: int = 3) -> str:
    shown = ", ".join(entries[:limit])
    more = len(entries) - limit
    return f"{shown}, ... ({len(entries)} entries)" if more > 0 else shown


class OutputFolder:
    """The output folder of one command run; see the module docstring for the rule.

    ``out``: the folder the user asked for. ``force``: allow a non-empty folder (replace only
    soundmap's own files). ``inputs``: the command's input files (None entries are skipped),
    never replaced. ``will_write``: relative paths of the files the command writes (checked
    against the inputs and the folder's content before any processing). ``command``: recorded in
    the manifest.

    Entering the context checks everything, creates the staging folder and returns its path;
    leaving it without an exception moves the files into place (:attr:`written` then lists
    them), leaving it with one (or Ctrl-C) removes the staging folder and leaves ``out`` alone.
    """

    def __init__(self, out: str | Path, *, force: bool = False,
                 inputs: Iterable[str | Path | None] = (), will_write: Iterable[str] = (),
                 command: str = "soundmap") -> None:
        self.out = Path(out)
        self.force = force
        self.inputs = [Path(p) for p in inputs if p is not None and str(p) != ""]
        self.will_write: list[str] = []
        for name in will_write:
            rel = _relative(name)
            if rel is None:
                raise ValueError(f"will_write entries must be relative paths, got {name!r}")
            self.will_write.append(rel)
        self.command = command
        self.target = self.out.resolve()
        self.staging: Path | None = None
        self.written: list[str] = []
        self._previous: dict[str, str | None] = {}
        self._created: list[Path] = []  # parent folders this run created, outermost first

    # -- checks -------------------------------------------------------------------------------

    def _check(self) -> None:
        out, target = self.out, self.target
        if target.exists() or target.is_symlink():
            if not target.is_dir():
                raise InputError(f"--out {out} exists and is not a folder; choose a new or empty "
                                 "folder")
            entries = _listing(target)
            if entries and not self.force:
                raise InputError(f"--out {out} is not empty ({_describe(entries)}); choose a new "
                                 "or empty folder, or pass --force to replace only soundmap's own "
                                 "files in it")
            if not os.access(target, os.W_OK | os.X_OK):
                raise InputError(f"--out {out}: no permission to write in it")
            self._previous = read_manifest(target) if entries else {}
        else:
            ancestor = target.parent
            while not (ancestor.exists() or ancestor.is_symlink()):
                ancestor = ancestor.parent
            if not ancestor.is_dir():
                raise InputError(f"--out {out}: cannot create it, {ancestor} is a file, not a "
                                 "folder")
        self._check_collisions(self.will_write)
        self._check_inputs(self.will_write)

    def _check_collisions(self, names: Iterable[str]) -> None:
        """A file to write must not land on a folder, nor under something that is not one."""
        for rel in names:
            dest = self.target / rel
            if dest.is_dir() and not dest.is_symlink():
                raise InputError(f"--out {self.out}: {rel} is a folder there; soundmap writes a "
                                 "file of that name and does not replace folders")
            for parent in list(dest.parents)[: len(PurePosixPath(rel).parts) - 1]:
                if parent.is_symlink():  # writing through it would land outside DIR
                    raise InputError(f"--out {self.out}: {parent.relative_to(self.target)} is "
                                     f"a link there, but soundmap writes the folder of {rel}")
                if parent.exists() and not parent.is_dir():
                    raise InputError(f"--out {self.out}: {parent.relative_to(self.target)} is "
                                     f"a file there, but soundmap writes the folder of {rel}")

    def _input_at(self, rel: str) -> Path | None:
        """The input that ``rel`` in the output folder is (same path or same file), if any."""
        dest = self.target / rel
        real = dest.resolve()
        for given in self.inputs:
            if real == given.resolve():
                return given
            if dest.exists() and given.exists():
                try:
                    if os.path.samefile(dest, given):
                        return given
                except OSError:
                    pass
        return None

    def _check_inputs(self, names: Iterable[str]) -> None:
        """Refuse when a file to be written is one of the inputs."""
        for rel in names:
            given = self._input_at(rel)
            if given is not None:
                raise InputError(f"input {given} would be replaced by the output "
                                 f"{self.out / rel}; choose another --out folder (soundmap "
                                 "never writes over its inputs)")

    # -- staging ------------------------------------------------------------------------------

    def _stage(self) -> Path:
        target = self.target
        missing = []
        p = target.parent
        while not (p.exists() or p.is_symlink()):
            missing.append(p)
            p = p.parent
        for folder in reversed(missing):
            try:
                folder.mkdir()
            except FileExistsError:
                continue
            except OSError as e:
                self._remove_created()
                raise InputError(f"--out {self.out}: cannot create {folder} "
                                 f"({e.strerror or e})") from e
            self._created.append(folder)
        try:
            self.staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.soundmap-",
                                                 dir=target.parent))
        except OSError as e:
            self._remove_created()
            raise InputError(f"--out {self.out}: cannot write in {target.parent} "
                             f"({e.strerror or e}); choose another folder") from e
        return self.staging

    def _remove_created(self) -> None:
        for folder in reversed(self._created):
            try:
                folder.rmdir()  # only if it stayed empty
            except OSError:
                break
        self._created = []

    def _abort(self) -> None:
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None
        self._remove_created()

    # -- commit -------------------------------------------------------------------------------

    def _staged_files(self) -> list[str]:
        assert self.staging is not None
        files = []
        for root, dirs, names in os.walk(self.staging):
            dirs.sort()
            for name in sorted(names):
                rel = (Path(root) / name).relative_to(self.staging).as_posix()
                if rel != MANIFEST:
                    files.append(rel)
        return files

    def _set_modes(self) -> None:
        assert self.staging is not None
        mask = _umask()
        os.chmod(self.staging, 0o777 & ~mask)
        for root, dirs, names in os.walk(self.staging):
            for d in dirs:
                os.chmod(Path(root) / d, 0o777 & ~mask)
            for name in names:
                p = Path(root) / name
                if not p.is_symlink():
                    os.chmod(p, 0o666 & ~mask)

    def _write_manifest(self, files: list[str]) -> None:
        assert self.staging is not None
        data = {
            "format": "soundmap-output", "version": 1, "command": self.command,
            "time": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "files": files,
            "sha256": {rel: _sha256(self.staging / rel) for rel in files},
        }
        (self.staging / MANIFEST).write_text(json.dumps(data, indent=1) + "\n")

    def _commit(self) -> None:
        assert self.staging is not None
        files = self._staged_files()
        self._write_manifest(files)
        self._set_modes()
        target = self.target
        # Check again: the folder may have changed while the command ran.
        if not (target.exists() or target.is_symlink()):
            os.rename(self.staging, target)
            self.staging = None
            self.written = files
            return
        if not target.is_dir():
            raise InputError(f"--out {self.out} is no longer a folder; nothing was written")
        self._check_collisions(files)
        self._check_inputs(files)
        if not self.force:
            taken = [rel for rel in files if (target / rel).exists() or (target / rel).is_symlink()]
            if taken:
                raise InputError(f"--out {self.out}: {_describe(taken)} appeared there while "
                                 "the command ran; nothing was written (pass --force to "
                                 "replace them)")
        for rel in files:
            dest = target / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.staging / rel, dest)
        self._remove_stale(set(files))
        os.replace(self.staging / MANIFEST, target / MANIFEST)
        shutil.rmtree(self.staging, ignore_errors=True)
        self.staging = None
        self.written = files

    def _remove_stale(self, kept: set[str]) -> None:
        """Remove the files of the previous manifest that this run did not write again, if they
        are still what soundmap wrote (a file changed since is the user's and stays) and are not
        an input of this run."""
        for rel, digest in self._previous.items():
            if rel in kept or self._input_at(rel) is not None:
                continue
            dest = self.target / rel
            if dest.is_symlink() or not dest.is_file():
                continue
            if digest is not None and _sha256(dest) != digest:
                continue
            dest.unlink()
            for parent in list(dest.parents)[: len(PurePosixPath(rel).parts) - 1]:
                try:
                    parent.rmdir()  # a sub-folder that only held soundmap's files
                except OSError:
                    break

    # -- context manager ----------------------------------------------------------------------

    def __enter__(self) -> Path:
        self._check()
        return self._stage()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is not None:
            self._abort()
            return
        try:
            self._commit()
        except BaseException:
            self._abort()
            raise
        self._created = []
