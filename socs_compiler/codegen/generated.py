"""The output IR of the emit stage: the generated files of one system."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GeneratedModel:
    """The generated files of one system: ``files`` is (file name, text), sorted by name."""

    name: str
    files: tuple[tuple[str, str], ...]

    def text(self, filename: str) -> str:
        return dict(self.files)[filename]

    @property
    def filenames(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.files)


class EmitError(Exception):
    pass
