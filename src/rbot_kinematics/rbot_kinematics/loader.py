"""One entry point for a robot model from a name or a file: :func:`load_model`.

It sits above both readers (``model.RobotModel.from_yaml`` and ``urdf.model_from_urdf_file``) so that neither
imports the other: the URDF importer depends on the model, the model on neither.
"""
from __future__ import annotations

from .errors import ModelError
from .model import RobotModel, data_path
from .urdf import model_from_urdf_file

__all__ = ["load_model"]


def load_model(spec: str, base: str | None = None, tip: str | None = None) -> RobotModel:
    """A model from ``"ur5e"`` (the shipped default), a ``.urdf`` path or a ``.yaml``/``.yml`` path.

    ``base``/``tip`` pick the chain: for a URDF they select it in the link tree; for YAML models (and
    ``"ur5e"``) they select a sub-chain of the model's frames (:meth:`RobotModel.subchain`).
    """
    spec = str(spec)
    if spec == "ur5e":
        model = RobotModel.from_yaml(data_path("ur5e.yaml"))
    elif spec.lower().endswith((".urdf", ".xml")):
        return model_from_urdf_file(spec, base_frame=base, tip_frame=tip)
    elif spec.lower().endswith((".yaml", ".yml")):
        model = RobotModel.from_yaml(spec)
    else:
        raise ModelError(f"model: expected 'ur5e', a .urdf or a .yaml path, got {spec!r}")
    return model.subchain(base, tip) if (base or tip) else model
