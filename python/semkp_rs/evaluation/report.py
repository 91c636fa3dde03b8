"""The one report writer of both evaluations: a run's output folder, what it holds, and how a later
run knows it as its own.

Every file goes through :func:`semkp_rs.files.write_atomically` (a reader never sees half a
file; an interrupted run leaves no partial one). A rerun into the same folder first removes the
earlier run's outputs — only when the folder is recognised as one of that kind's, so ``--out`` at
a folder of other files (a dataset root) changes none of them. A run is recognised by its
:data:`RUN_MARKER`, written as the run begins (so a run cut off by Ctrl-C is still recognised
and cleared by the next), or by the summary a finished run left.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semkp_rs.files import write_atomically

#: The sub-folder of a report that holds its overlay PNGs.
OVERLAY_FOLDER = "overlays"
#: The hidden file that names the kind of run that writes into a folder (its one line).
RUN_MARKER = ".semkp-run"


@dataclass(frozen=True)
class ReportLayout:
    """What one ``kind`` of run writes: ``files`` (names or glob patterns) in the folder,
    overlays in :data:`OVERLAY_FOLDER` whose names match ``overlay_names`` (a regular
    expression), and ``finished(folder)``, which recognises the summary a finished run of this
    kind leaves (in a folder another kind marked last, or written before :data:`RUN_MARKER`)."""

    kind: str
    files: tuple[str, ...]
    overlay_names: str
    finished: Callable[[Path], bool]

    def is_ours(self, out: Path) -> bool:
        """Whether ``out`` holds a run of this kind, cut off (its marker) or finished."""
        try:
            marked = (out / RUN_MARKER).read_text(errors="replace").strip() == self.kind
        except OSError:
            marked = False
        return marked or self.finished(out)

    def outputs(self, out: Path) -> list[Path]:
        """The files of this layout in ``out``, sorted by name, overlays not included."""
        found = {f for pattern in self.files for f in out.glob(pattern) if f.is_file()}
        return sorted(found, key=lambda f: f.name)

    def overlays(self, out: Path) -> list[Path]:
        """This layout's overlays in ``out``, sorted by name."""
        folder = out / OVERLAY_FOLDER
        if not folder.is_dir():
            return []
        rule = re.compile(self.overlay_names)
        return sorted(f for f in folder.iterdir() if f.is_file() and rule.fullmatch(f.name))


class Report:
    """A run's output folder of one :class:`ReportLayout`. :meth:`begin` makes the folder and
    clears an earlier run of the same kind; the writers write one file each, atomically."""

    def __init__(self, out: str | Path, layout: ReportLayout):
        self.out = Path(out)
        self.layout = layout

    def begin(self) -> Report:
        """Make the folder, remove an earlier run's outputs when it holds one of this kind, and
        mark the folder as this kind's. Call it once every input is known to be good: a run
        refused before it removes nothing."""
        self.out.mkdir(parents=True, exist_ok=True)
        if self.layout.is_ours(self.out):
            for f in self.layout.outputs(self.out) + self.layout.overlays(self.out):
                f.unlink()
        self.text(RUN_MARKER, self.layout.kind + "\n")
        return self

    def path(self, name: str) -> Path:
        """Where the file ``name`` goes (for writers of their own format, e.g. BOP's CSV)."""
        return self.out / name

    def json(self, name: str, data, indent: int | None = None) -> Path:
        return write_atomically(self.path(name), lambda f: json.dump(data, f, indent=indent))

    def text(self, name: str, text: str) -> Path:
        return write_atomically(self.path(name), lambda f: f.write(text))

    def png(self, name: str, rgb: np.ndarray) -> Path:
        from semkp_rs.viz import save_png

        save_png(self.path(name), rgb)
        return self.path(name)

    def overlay(self, name: str, rgb: np.ndarray) -> Path:
        """An overlay PNG, ``overlays/<name>`` (a name the layout's ``overlay_names`` match, so a
        rerun clears it)."""
        return self.png(f"{OVERLAY_FOLDER}/{name}", rgb)

    def curves(
        self,
        name: str,
        curves: Sequence[tuple[str, np.ndarray, np.ndarray]],
        x_label: str,
        x_max: float,
        y_label: str = "share",
        title: str | None = None,
    ) -> Path:
        """A PNG of cumulative error curves (:func:`semkp_rs.evaluation.evaluators.error_curves`)."""
        from semkp_rs.viz import line_plot

        return self.png(name, line_plot(list(curves), x_label, y_label, x_max, title=title))

    def written(self) -> list[str]:
        """The files this layout left in the folder, sorted; overlays last, as ``overlays/<name>``."""
        names = [f.name for f in self.layout.outputs(self.out)]
        return names + [f"{OVERLAY_FOLDER}/{f.name}" for f in self.layout.overlays(self.out)]

    def describe(self) -> str:
        """One line for the CLI: ``wrote a, b and 3 overlays/*.png to out/``."""
        overlays = self.layout.overlays(self.out)
        names = [f.name for f in self.layout.outputs(self.out)]
        also = f" and {len(overlays)} {OVERLAY_FOLDER}/*.png" if overlays else ""
        return f"wrote {', '.join(names)}{also} to {self.out}/"
