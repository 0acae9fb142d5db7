"""An FMU archive extracted once to a private temporary folder (under this process's
folder ``$TMPDIR/fmukf-<pid>``, see :mod:`fmukf.isolation.tempdirs`).

Extraction refuses members that would land outside the target folder (absolute
paths, drive letters, backslashes, ``..`` components: the "zip slip"), naming the
member. The folder is removed by :meth:`FmuArchive.close` or, at the latest, when
the archive object is garbage collected (:func:`weakref.finalize`).
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import weakref
import zipfile
from pathlib import Path, PurePosixPath

from fmukf.errors import FMUError
from fmukf.fmu.limits import ZIP_ERRORS, check_fmu_path, corrupt, open_checked
from fmukf.isolation.tempdirs import process_folder


def platform_folders(fmi_version: str) -> tuple[str, ...]:
    """Names of ``binaries/`` sub-folders that hold a binary for this platform."""
    import fmpy

    if fmi_version == "2.0":
        return (fmpy.platform,)
    return (fmpy.platform_tuple,)


def has_platform_binary(path: Path, fmi_version: str) -> bool:
    """Whether the FMU at ``path`` (a ``.fmu`` file or an extracted folder) holds anything
    under ``binaries/`` for this platform; an archive that cannot be listed counts as
    holding one (its damage is then the error to report, not a missing platform)."""
    folders = platform_folders(fmi_version)
    path = Path(path)
    if path.is_dir():
        return any((path / "binaries" / f).is_dir() for f in folders)
    try:
        with open_checked(path) as zf:
            names = zf.namelist()
    except Exception:  # noqa: BLE001 - damaged: the loader's own error says how
        return True
    return any(n.startswith(f"binaries/{f}/") for f in folders for n in names)


def shared_library_extension() -> str:
    import fmpy

    return fmpy.sharedLibraryExtension


def check_member_name(archive: Path, name: str) -> None:
    """Raise :class:`FMUError` if ZIP member ``name`` could escape the extraction folder."""
    parts = PurePosixPath(name).parts
    if (not name or "\\" in name or name.startswith("/") or ":" in parts[0]
            or ".." in parts):
        raise FMUError(f"{archive}: archive member {name!r} would be extracted outside the FMU "
                       f"folder (absolute path, drive letter, backslash or '..'); refusing to "
                       f"extract this FMU")


def safe_extract(archive: Path, target: Path) -> None:
    """Extract ``archive`` into ``target``, checking every member name and the archive's
    limits (:mod:`fmukf.fmu.limits`) first."""
    target = target.resolve()
    with open_checked(archive) as zf:
        infos = zf.infolist()
        for info in infos:
            check_member_name(archive, info.filename)
            dest = (target / info.filename).resolve()
            if dest != target and target not in dest.parents:
                raise FMUError(f"{archive}: archive member {info.filename!r} resolves to {dest}, "
                               f"outside the extraction folder {target}")
        for info in infos:
            try:
                zf.extract(info, target)
            except OSError as exc:  # the disk, or a member that is a file and a folder
                raise FMUError(f"{archive}: cannot extract archive member {info.filename!r} "
                               f"to {target}: {exc.strerror or exc}") from exc
            except ZIP_ERRORS as exc:
                raise corrupt(archive, exc) from exc


class FmuArchive:
    """The files of one FMU on disk (extracted from a ``.fmu`` or an existing folder)."""

    def __init__(self, path: str | Path):
        path = check_fmu_path(Path(path))
        self.source = path
        if path.is_dir():
            self.directory = path
            self._finalizer = None
        else:
            if not zipfile.is_zipfile(path):
                raise FMUError(f"{path} is not an FMU (not a ZIP archive)")
            tmp = Path(tempfile.mkdtemp(prefix="fmu_", dir=process_folder()))
            try:
                safe_extract(path, tmp)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
            self.directory = tmp
            self._finalizer = weakref.finalize(self, shutil.rmtree, str(tmp), True)

    def library_path(self, fmi_version: str, model_identifier: str) -> Path:
        """Path of the shared library for this platform, or :class:`FMUError` naming what exists."""
        binaries = self.directory / "binaries"
        expected = platform_folders(fmi_version)
        filename = model_identifier + shared_library_extension()
        for folder in expected:
            candidate = binaries / folder / filename
            if candidate.is_file():
                return candidate
        present = (sorted(p.name for p in binaries.iterdir() if p.is_dir())
                   if binaries.is_dir() else [])
        present_txt = ", ".join(present) if present else "none"
        has_sources = (self.directory / "sources").is_dir()
        hint = (" The FMU ships C sources; build a binary with "
                "fmpy.util.compile_platform_binary or fmukf's example builder."
                if has_sources else "")
        raise FMUError(
            f"{self.source}: no binary for this platform ({sys.platform}): expected "
            f"binaries/{expected[0]}/{filename}; binary folders present: {present_txt}.{hint}")

    def close(self) -> None:
        """Remove the extracted files (no-op for an FMU given as a folder)."""
        if self._finalizer is not None:
            self._finalizer()

    @property
    def closed(self) -> bool:
        return self._finalizer is not None and not self._finalizer.alive

    def __enter__(self) -> "FmuArchive":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
