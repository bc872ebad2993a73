"""Opening a project: its folder, its SQLite connection, the schema migrations, and the one
transaction helper every write goes through (:meth:`Database._writing`, which raises the revision)."""

from __future__ import annotations

import os
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Self

import sqlite_utils

from tng_studio import checks
from tng_studio.errors import StoreError
from tng_studio.store.files import nonempty
from tng_studio.store.records import DB_NAME
from tng_studio.store.schema import MIGRATIONS, SCHEMA_VERSION


def validate_project_name(name: str) -> str:
    return checks.project_name(name)


class Database:
    """One project folder and its open database (the base of :class:`~tng_studio.store.ProjectStore`)."""

    def __init__(self, root: Path, db: sqlite_utils.Database) -> None:
        self.root = root
        self.db = db
        self.is_copy = False  # reads a copy of the database (open_copy): every write is refused

    # ---- opening ---------------------------------------------------------------------------

    @classmethod
    def create(cls, root: Path | str, world: str, exist_ok: bool = False) -> Self:
        """Create the project folder ``root`` (its last part is the project name)."""
        root = Path(root)
        validate_project_name(root.name)
        if (root / DB_NAME).exists():
            if exist_ok:
                return cls.open(root)
            raise StoreError(f"{root}: a project already exists there; open it, or choose another name")
        if root.exists() and any(root.iterdir()):
            raise StoreError(f"{root}: the folder exists and is not an empty project; choose another name")
        for sub in ("images", "snapshots", "models", "runs"):
            (root / sub).mkdir(parents=True, exist_ok=True)
        # The database is built under a temporary name and linked into place whole: a process that
        # opens the project meanwhile (a job, `project show`, a second studio) never sees a file
        # without its schema, and of two creating at once exactly one wins.
        building = root / f".{DB_NAME}.{os.getpid()}.tmp"
        building.unlink(missing_ok=True)
        store = cls(root, cls._connect(building))
        try:
            store._migrate()
            with store.db.conn:
                store.db.table("meta").insert_all(
                    [
                        {"key": "name", "value": root.name},
                        {"key": "world", "value": world},
                        {"key": "created", "value": repr(time.time())},
                    ],
                    replace=True,
                )
            store.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        finally:
            store.db.conn.close()  # the last connection: SQLite folds the WAL into the file and removes it
        try:
            try:
                os.link(building, root / DB_NAME)
            except FileExistsError:
                raise
            except OSError:  # a filesystem without hard links: rename, unless one appeared meanwhile
                if (root / DB_NAME).exists():
                    raise FileExistsError(root / DB_NAME) from None
                os.replace(building, root / DB_NAME)
        except FileExistsError:
            if not exist_ok:
                raise StoreError(f"{root}: a project was created there meanwhile; open it, or choose another name") from None
        finally:
            for leftover in (building, building.with_name(building.name + "-wal"), building.with_name(building.name + "-shm")):
                leftover.unlink(missing_ok=True)
        return cls.open(root)

    @classmethod
    def open(cls, root: Path | str, verify: bool = True) -> Self:
        """Open an existing project, migrating its schema forward. An existing file is never
        re-initialised: an empty, damaged or unknown-version database is a StoreError naming the
        file and the fix. ``verify`` runs SQLite's quick_check (about 0.3 ms per 1000 frames);
        ``project check`` opens without it to report the damage itself."""
        root = Path(root)
        path = root / DB_NAME
        if not root.is_dir():
            raise StoreError(f"{root}: no such project folder; create it with `tng-studio record --project ...`")
        if not path.is_file():
            raise StoreError(f"{root}: not a TNG Studio project (no {DB_NAME}); point at a project folder")
        restore = f"restore {DB_NAME} from a backup (the images and models in {root} are kept)"
        if path.stat().st_size == 0 and not nonempty(path.with_name(DB_NAME + "-wal")):
            raise StoreError(f"{path}: the project database is empty (0 bytes); {restore}")
        db = cls._connect(path)
        try:
            version = int(db.execute("PRAGMA user_version").fetchone()[0])
            if version > SCHEMA_VERSION:
                raise StoreError(
                    f"{path}: schema version {version} is newer than this TNG Studio understands ({SCHEMA_VERSION}); "
                    "upgrade TNG Studio to open it"
                )
            if version < 1:
                raise StoreError(
                    f"{path}: schema version {version} is not one TNG Studio writes (1 to {SCHEMA_VERSION}): "
                    f"the file is not an initialised project database or was altered; {restore}"
                )
            if verify and (result := db.execute("PRAGMA quick_check(1)").fetchone()[0]) != "ok":
                raise StoreError(
                    f"{path}: the project database is damaged ({' '.join(str(result).split())}); "
                    f"run `tng-studio project check` on it, or {restore}"
                )
            store = cls(root, db)
            store._migrate()
        except sqlite3.DatabaseError as exc:
            db.conn.close()
            raise StoreError(f"{path}: the project database is damaged or not SQLite ({exc}); {restore}") from exc
        except StoreError:
            db.conn.close()
            raise
        return store

    # ---- copies: what a reader on another machine opens ---------------------------------------

    def copy_database(self, dest: Path) -> Path:
        """Copy the database, consistent as of one transaction, to ``dest`` (written under a
        temporary name and renamed into place), for readers that must not open the live file.

        SQLite's WAL mode needs the shared memory of one machine, so a process on another machine
        must never open ``project.db`` over a shared folder; it opens a copy, which nobody
        writes (:meth:`open_copy`). The copy is in rollback-journal mode: a reader needs no
        ``-wal`` or ``-shm`` file beside it."""
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(f".{dest.name}.{os.getpid()}.tmp")
        tmp.unlink(missing_ok=True)
        try:
            copy = sqlite3.connect(str(tmp))
            try:
                self.db.conn.backup(copy)
                copy.execute("PRAGMA journal_mode=DELETE")
            finally:
                copy.close()
            os.replace(tmp, dest)
        except (OSError, sqlite3.Error) as exc:
            tmp.unlink(missing_ok=True)
            raise StoreError(f"{dest}: could not write a copy of the project database ({exc}); free disk space and retry") from exc
        return dest

    @classmethod
    def open_copy(cls, root: Path | str, copy: Path | str) -> Self:
        """A read-only store of the project folder ``root`` whose rows come from ``copy`` (made by
        :meth:`copy_database`): images, models and caches are read from ``root``; every write to
        the database fails. Refused, naming the fix, when either is missing or the copy's schema is
        not this code's (a worker running another TNG Studio version than the head)."""
        root = Path(root)
        if not root.is_dir():
            raise StoreError(
                f"{root}: no such project folder on this machine; every machine of a cluster must see the projects "
                "folder at the same path (a shared folder mounted there)"
            )
        conn = cls._connect_copy(Path(copy))
        store = cls(root, sqlite_utils.Database(conn))
        store.is_copy = True
        store._check_copy_version(Path(copy))
        return store

    def follow_copy(self, copy: Path | str) -> None:
        """Read from a newer ``copy`` of the same project from now on (the same store object, so
        every holder of it sees the new rows)."""
        conn = self._connect_copy(Path(copy))
        old, self.db = self.db, sqlite_utils.Database(conn)
        old.conn.close()
        self._check_copy_version(Path(copy))

    @staticmethod
    def _connect_copy(path: Path) -> sqlite3.Connection:
        if not path.is_file():
            raise StoreError(
                f"{path}: no such copy of the project database on this machine; every machine of a cluster must see "
                "the projects folder at the same path (a shared folder mounted there)"
            )
        # immutable: nobody writes a copy, so SQLite needs no locks (which shared folders may not provide).
        return sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro&immutable=1", uri=True, check_same_thread=False)

    def _check_copy_version(self, path: Path) -> None:
        version = int(self.db.execute("PRAGMA user_version").fetchone()[0])
        if version != SCHEMA_VERSION:
            raise StoreError(
                f"{path}: schema version {version}, this TNG Studio writes {SCHEMA_VERSION}; install the same "
                "TNG Studio version on every machine of the cluster"
            )

    @staticmethod
    def _connect(path: Path) -> sqlite_utils.Database:
        conn: sqlite3.Connection | None = None
        try:
            conn = sqlite3.connect(str(path), timeout=10.0, check_same_thread=False)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
            conn.execute("PRAGMA foreign_keys=ON")
        except sqlite3.DatabaseError as exc:
            if conn is not None:
                conn.close()
            raise StoreError(
                f"{path}: not a readable project database ({exc}); restore {DB_NAME} from a backup, or point at a project folder"
            ) from exc
        return sqlite_utils.Database(conn)

    def _migrate(self) -> None:
        version = int(self.db.execute("PRAGMA user_version").fetchone()[0])
        for target in range(version + 1, SCHEMA_VERSION + 1):
            with self.db.conn:
                MIGRATIONS[target](self.db)
                self.db.execute(f"PRAGMA user_version = {target}")

    def close(self) -> None:
        self.db.conn.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def name(self) -> str:
        return self.root.name

    def _bump(self) -> None:
        """Raise the revision, inside the caller's transaction."""
        self.db.execute(
            "INSERT INTO meta (key, value) VALUES ('revision', '1') ON CONFLICT(key) DO UPDATE SET value = CAST(value AS INTEGER) + 1"
        )

    def revision(self) -> int:
        """A counter that goes up with every change a reader shows (see :meth:`_writing`), in any
        process: one cheap query tells a watcher whether the project changed since it last looked."""
        row = self.db.execute("SELECT value FROM meta WHERE key = 'revision'").fetchone()
        return int(row[0]) if row else 0

    @property
    def world(self) -> str:
        row = self.db.execute("SELECT value FROM meta WHERE key = 'world'").fetchone()
        return str(row[0]) if row else "office"

    @contextmanager
    def _writing(self, what: str, bump: bool = True) -> Iterator[None]:
        """One transaction; storage failures become a StoreError naming what was being written.
        With ``bump`` the project's :meth:`revision` goes up in the same transaction: every change a
        reader shows (trajectories, passes started or ended, marks, edges, jobs queued or ended,
        models) bumps it; the frames and progress events that stream in while recording or
        training do not (their counters are read live)."""
        if self.is_copy:
            raise StoreError(
                f"{self.root}: could not save {what}: this store reads a copy of the project's database (a job running "
                "elsewhere than the program that started it); a job changes the project through its context "
                "(JobContext.commit), which hands the write to that program"
            )
        try:
            with self.db.conn:
                yield
                if bump:
                    self._bump()
        except sqlite3.OperationalError as exc:
            raise StoreError(
                f"{self.root}: could not save {what}: {exc}; free disk space and retry — what was saved before is kept"
            ) from exc

    def integrity_check(self) -> str:
        """SQLite's full integrity check: "ok", or the first problems it found, one a line."""
        return "\n".join(str(r[0]) for r in self.db.execute("PRAGMA integrity_check(20)").fetchall())
