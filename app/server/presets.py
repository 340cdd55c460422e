"""Gain presets: one JSON file per preset under ``<data dir>/presets/``.

Writes are atomic (a temporary file in the same folder, fsynced, then renamed
over the old one), so a crash in the middle of a save leaves the old preset
intact. Names are restricted to a safe alphabet so a name can never escape the
folder.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

from controller.config import RobotConfig
from controller.errors import PushlabError
from controller.gains import Gains

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class PresetError(PushlabError, ValueError):
    pass


class PresetNotFound(PushlabError, KeyError):
    pass


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that readers see the old or the new file, never half."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class PresetStore:
    """Presets of one robot."""

    def __init__(self, data_dir: str | Path, config: RobotConfig) -> None:
        self.dir = Path(data_dir) / "presets" / config.name
        self.dir.mkdir(parents=True, exist_ok=True)
        self.config = config

    def _path(self, name: str) -> Path:
        if not NAME_RE.match(name):
            raise PresetError(f"preset name {name!r} is not valid: 1-64 of A-Z a-z 0-9 _ . -, not starting "
                              "with . _ or -")
        return self.dir / f"{name}.json"

    def names(self) -> list[str]:
        return sorted(p.stem for p in self.dir.glob("*.json"))

    def load(self, name: str) -> Gains:
        path = self._path(name)
        if not path.is_file():
            raise PresetNotFound(f"no preset named {name!r}; saved presets: {', '.join(self.names()) or 'none'}")
        try:
            data = json.loads(path.read_text())["gains"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise PresetError(f"preset {name!r} ({path}) is not a saved gains file: {exc}") from exc
        return Gains.from_dict(self.config, data)

    def save(self, name: str, gains: Gains) -> None:
        path = self._path(name)
        atomic_write_text(path, json.dumps({"robot": self.config.name, "gains": gains.to_dict()}, indent=2))

    def delete(self, name: str) -> None:
        path = self._path(name)
        if not path.is_file():
            raise PresetNotFound(f"no preset named {name!r}")
        path.unlink()


class ActivePreset:
    """Which preset was made live last, so a restarted server comes back with it."""

    def __init__(self, data_dir: str | Path, config: RobotConfig) -> None:
        self.path = Path(data_dir) / "state" / f"{config.name}.json"

    def get(self) -> str | None:
        try:
            return json.loads(self.path.read_text()).get("active_preset")
        except (OSError, ValueError):
            return None

    def set(self, name: str | None) -> None:
        atomic_write_text(self.path, json.dumps({"active_preset": name}))
