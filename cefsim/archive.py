"""``.npz`` archives of the data classes (SPEC §11 files and stored artifacts)."""

from __future__ import annotations

import io


class NpzArchive:
    """``to_bytes``, ``from_bytes`` and ``save`` of a class from its own ``write(binary
    file)`` (``np.savez`` array by array) and ``load(path or binary file)`` (``np.load``):
    every way in and out goes through those two, so a file is never held whole."""

    def to_bytes(self) -> bytes:
        buffer = io.BytesIO()
        self.write(buffer)
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes):
        return cls.load(io.BytesIO(data))

    def save(self, path) -> None:
        """Write the archive to ``path`` (the exact name given)."""
        with open(path, "wb") as f:
            self.write(f)
