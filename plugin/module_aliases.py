"""The module paths of orthoap before its subpackages (``orthoap.analysis`` …), kept importable.

Each old path is the same module object as its new one (``import orthoap.analysis`` gives
``orthoap.workflows.analysis``), so attribute access, ``monkeypatch`` and pickling behave alike.
``install()`` puts one finder at the head of ``sys.meta_path`` (once); it answers only the old
paths below, and nothing is imported until asked for.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

__all__ = ["MOVED", "install"]

MOVED = {
    "orthoap.adaptive": "orthoap.quality.adaptive",
    "orthoap.adjust_options": "orthoap.solve.adjust_options",
    "orthoap.adjustment": "orthoap.solve.adjustment",
    "orthoap.advice": "orthoap.report.advice",
    "orthoap.analysis": "orthoap.workflows.analysis",
    "orthoap.analysis_options": "orthoap.workflows.analysis_options",
    "orthoap.analysis_record": "orthoap.workflows.analysis_record",
    "orthoap.ap": "orthoap.model.ap",
    "orthoap.ap_effect": "orthoap.quality.ap_effect",
    "orthoap.block": "orthoap.model.block",
    "orthoap.blunders": "orthoap.quality.blunders",
    "orthoap.camera": "orthoap.model.camera",
    "orthoap.cofactors": "orthoap.solve.cofactors",
    "orthoap.colmap_input": "orthoap.workflows.colmap_input",
    "orthoap.commands": "orthoap.cli.commands",
    "orthoap.compare": "orthoap.workflows.compare",
    "orthoap.control_fit": "orthoap.quality.control_fit",
    "orthoap.cross_validation": "orthoap.quality.cross_validation",
    "orthoap.datum": "orthoap.solve.datum",
    "orthoap.doming": "orthoap.quality.doming",
    "orthoap.export_colmap": "orthoap.workflows.export_colmap",
    "orthoap.geometry": "orthoap.model.geometry",
    "orthoap.gnss_report": "orthoap.report.gnss_report",
    "orthoap.html_kit": "orthoap.report.html_kit",
    "orthoap.layout": "orthoap.solve.layout",
    "orthoap.linalg": "orthoap.solve.linalg",
    "orthoap.normal_equations": "orthoap.solve.normal_equations",
    "orthoap.option_defaults": "orthoap.workflows.option_defaults",
    "orthoap.pipeline": "orthoap.workflows.pipeline",
    "orthoap.precision": "orthoap.solve.precision",
    "orthoap.prior_fit": "orthoap.quality.prior_fit",
    "orthoap.refine": "orthoap.workflows.refine",
    "orthoap.report_html": "orthoap.report.report_html",
    "orthoap.results": "orthoap.report.results",
    "orthoap.rotation": "orthoap.model.rotation",
    "orthoap.schema": "orthoap.report.schema",
    "orthoap.selection": "orthoap.quality.selection",
    "orthoap.simulate": "orthoap.workflows.simulate",
    "orthoap.statistics": "orthoap.quality.statistics",
    "orthoap.step": "orthoap.solve.step",
    "orthoap.study": "orthoap.workflows.study",
    "orthoap.study_report": "orthoap.report.study_report",
    "orthoap.vce": "orthoap.quality.vce",
}


def _target(name: str) -> str | None:
    """The new dotted path of ``name`` (an old module, or a module inside an old package), or None."""
    if name in MOVED:
        return MOVED[name]
    head, _, tail = name.rpartition(".")
    while head:
        if head in MOVED:
            return f"{MOVED[head]}.{name[len(head) + 1 :]}"
        head, _, _ = head.rpartition(".")
    return None


class _MovedModules:
    """Finder and loader of the old paths: the loader hands back the module at the new path.

    The import protocol by its methods, without importlib.abc's base classes (they import
    importlib.resources: 35 ms of every start)."""

    def find_spec(self, name, path=None, target=None):
        new = _target(name) if name.startswith("orthoap.") else None
        return None if new is None else importlib.util.spec_from_loader(name, self, origin=new)

    def create_module(self, spec):
        module = importlib.import_module(spec.origin)
        spec.loader_state = module.__spec__  # the import system sets __spec__ to the old path's spec
        return module

    def exec_module(self, module) -> None:
        old = module.__spec__
        if old is not None and old.loader_state is not None:
            module.__spec__ = old.loader_state


def install() -> None:
    """Put the finder of the old paths on ``sys.meta_path`` (once per interpreter)."""
    if not any(isinstance(f, _MovedModules) for f in sys.meta_path):
        # first: a module inside an old package (orthoap.commands.demo) would else be found again, as a
        # second copy, through the new package's __path__
        sys.meta_path.insert(0, _MovedModules())
