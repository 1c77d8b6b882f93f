"""The versioned artifact store: zarr v3 under Icechunk.

Layout: every stage result is a zarr group ``artifacts/<stage>/<cache key>``
holding the artifact's arrays, its other fields as JSON attributes, and a
``provenance`` attribute (config, input keys, code and package versions, wall
time). Each write is one Icechunk commit, so a result is visible only once
committed: a process that dies mid-write leaves the branch at its previous
snapshot, and the next run recomputes.

Icechunk on a local filesystem has no atomic conditional writes, so concurrent
commits from several processes silently drop each other's work (REFERENCE.md
section 6). Every open-write-commit therefore runs under a file lock beside the
repository; computation happens outside the lock.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

os.environ.setdefault("ICECHUNK_LOG", "error")  # each open prints a warning to stdout otherwise

import icechunk  # noqa: E402
import zarr  # noqa: E402
import zarr.errors  # noqa: E402
from filelock import FileLock  # noqa: E402

from stages.errors import UserInputError  # noqa: E402

A = TypeVar("A")
ROOT = "artifacts"


class StoreError(UserInputError):
    """The store, a snapshot or a tag asked for does not exist or cannot be opened."""


def _group_path(stage: str, key: str) -> str:
    return f"{ROOT}/{stage}/{key}"


def save_artifact(group: zarr.Group, artifact: Any) -> None:
    """Write a dataclass artifact into ``group``: arrays as zarr arrays, the rest as attributes."""
    attrs: dict[str, Any] = {}
    for field in dataclasses.fields(artifact):
        value = getattr(artifact, field.name)
        if isinstance(value, np.ndarray):
            group.create_array(field.name, data=np.ascontiguousarray(value), overwrite=True)
        elif isinstance(value, float) and not math.isfinite(value):
            attrs[field.name] = repr(value)  # 'nan', 'inf': JSON (zarr attributes) has no such numbers
        else:
            attrs[field.name] = value
    group.attrs.update({"fields": attrs, "artifact": type(artifact).__name__})


def load_artifact(group: zarr.Group, cls: type[A]) -> A:
    """Read an artifact of dataclass type ``cls`` from ``group`` (inverse of :func:`save_artifact`)."""
    stored = group.attrs.get("artifact")
    if stored != cls.__name__:
        raise StoreError(f"group {group.path!r} holds a {stored!r}: expected a {cls.__name__!r}")
    attrs = dict(group.attrs["fields"])
    hints = typing.get_type_hints(cls)
    values = {}
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        if hints[field.name] is np.ndarray:
            values[field.name] = np.asarray(group[field.name][...])
        elif hints[field.name] is float and isinstance(attrs[field.name], str):
            values[field.name] = float(attrs[field.name])
        else:
            values[field.name] = attrs[field.name]
    return cls(**values)


class ArtifactStore:
    """A local (or object-storage) Icechunk repository of stage artifacts.

    Args:
        path: repository folder.
        branch: the branch results are committed to.
        create: create the repository now if it does not exist; otherwise it is
            created by the first write, so a run that fails before writing leaves
            no store behind (reads of a missing store find nothing).
    """

    def __init__(self, path: str | Path, branch: str = "main", create: bool = True) -> None:
        self.path = Path(path).expanduser().resolve()
        self.branch = branch
        self.lock = FileLock(str(self.path) + ".lock")
        self._repo: icechunk.Repository | None = None
        if create or self.path.exists():
            self._ensure_repo()
        else:
            self._check_creatable()

    @property
    def repo(self) -> icechunk.Repository:
        return self._ensure_repo()

    def exists(self) -> bool:
        """Whether the repository has been created."""
        return self._repo is not None or self.path.exists()

    def _check_creatable(self) -> None:
        """Fail now, not after a stage's work, where the first write could not create the repository.

        A folder is made and removed in the nearest existing ancestor (permission bits alone say
        nothing when running as root, nor on read-only mounts).
        """
        parent = self.path.parent
        while not parent.exists():
            parent = parent.parent
        if not parent.is_dir():
            raise StoreError(f"store {str(self.path)!r} cannot be created: {str(parent)!r} is not a folder")
        try:
            tempfile.TemporaryDirectory(dir=parent, prefix=".store-probe-").cleanup()
        except OSError as exc:
            raise StoreError(f"store {str(self.path)!r} cannot be created in {str(parent)!r}: "
                             f"{exc.strerror or type(exc).__name__}") from None

    def _ensure_repo(self) -> icechunk.Repository:
        if self._repo is None:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                with self.lock:
                    self._open(self.branch)
            except (OSError, icechunk.IcechunkError) as exc:
                message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise StoreError(f"store {str(self.path)!r} cannot be opened: {message}") from None
        assert self._repo is not None
        return self._repo

    def _open(self, branch: str) -> None:
        storage = icechunk.local_filesystem_storage(str(self.path))
        self._repo = icechunk.Repository.open_or_create(storage)
        branches = sorted(self.repo.list_branches())
        if branch not in branches:
            raise StoreError(f"store {str(self.path)!r} has no branch {branch!r}: expected one of {branches}")
        # Create the root group in a setup commit: two first writers would conflict on "/".
        try:
            has_root = ROOT in zarr.open_group(self.repo.readonly_session(branch=branch).store, mode="r")
        except zarr.errors.GroupNotFoundError:
            has_root = False
        if not has_root:
            session = self.repo.writable_session(branch)
            zarr.open_group(session.store, mode="a").require_group(ROOT)
            session.commit("create artifact root")

    def _root(self, snapshot: str | None = None, tag: str | None = None) -> zarr.Group:
        try:
            if tag is not None:
                session = self.repo.readonly_session(tag=tag)
            elif snapshot is not None:
                session = self.repo.readonly_session(snapshot_id=snapshot)
            else:
                session = self.repo.readonly_session(branch=self.branch)
        except icechunk.IcechunkError as exc:
            what = f"tag {tag!r}" if tag is not None else f"snapshot {snapshot!r}"
            raise StoreError(f"store {str(self.path)!r} has no {what} ({str(exc).splitlines()[0]})") from None
        return zarr.open_group(session.store, mode="r")

    def has(self, stage: str, key: str) -> bool:
        """Whether the branch tip holds the result of ``stage`` with cache ``key``."""
        return self.exists() and _group_path(stage, key) in self._root()

    def keys(self, stage: str, snapshot: str | None = None, tag: str | None = None) -> list[str]:
        """Cache keys of every stored result of ``stage``."""
        if not self.exists():
            return []
        root = self._root(snapshot, tag)
        if f"{ROOT}/{stage}" not in root:
            return []
        return sorted(root[f"{ROOT}/{stage}"].group_keys())

    def read(self, cls: type[A], key: str, snapshot: str | None = None, tag: str | None = None) -> A:
        """Load the artifact of type ``cls`` stored under ``key``."""
        root = self._root(snapshot, tag)
        path = _group_path(cls.STAGE, key)  # type: ignore[attr-defined]
        if path not in root:
            raise StoreError(f"store {str(self.path)!r} has no {cls.STAGE} result {key!r}")  # type: ignore[attr-defined]
        return load_artifact(root[path], cls)

    def provenance(self, stage: str, key: str, snapshot: str | None = None, tag: str | None = None) -> dict[str, Any]:
        """The provenance attributes of a stored result (at the tip, a snapshot or a tag)."""
        return dict(self._root(snapshot, tag)[_group_path(stage, key)].attrs["provenance"])

    def write(self, artifact: Any, key: str, provenance: Mapping[str, Any]) -> str | None:
        """Commit ``artifact`` under its stage and ``key``.

        Returns:
            The new snapshot id, or None when another process committed the same key first.
        """
        stage = type(artifact).STAGE
        path = _group_path(stage, key)
        self._ensure_repo()  # before the lock: its folder may not exist yet, and errors become StoreError
        with self.lock:
            session = self.repo.writable_session(self.branch)
            root = zarr.open_group(session.store, mode="a")
            if path in root:
                return None
            group = root.require_group(path)
            save_artifact(group, artifact)
            group.attrs["provenance"] = json.loads(json.dumps(dict(provenance), default=str))
            return session.commit(f"{stage} {key}")

    def tip(self) -> str:
        """Snapshot id at the branch tip."""
        return self.repo.lookup_branch(self.branch)

    def tag(self, name: str, snapshot: str | None = None) -> None:
        """Tag ``snapshot`` (default: the branch tip)."""
        with self.lock:
            snapshot = snapshot or self.tip()
            if name in self.repo.list_tags():
                if self.repo.lookup_tag(name) == snapshot:
                    return
                raise StoreError(
                    f"store {str(self.path)!r}: tag {name!r} already names another snapshot (tags are immutable)"
                )
            try:
                self.repo.create_tag(name, snapshot)
            except icechunk.IcechunkError as exc:
                raise StoreError(f"store {str(self.path)!r}: cannot tag {name!r}: {str(exc).splitlines()[0]}") from None

    def history(self) -> list[tuple[str, str]]:
        """(snapshot id, message) from the branch tip back to the repository's creation."""
        return [(s.id, s.message) for s in self.repo.ancestry(branch=self.branch)]
