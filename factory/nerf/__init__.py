"""Fast pure-PyTorch NeRF per scene: ``fit_scene`` / ``resume_fit`` over a ``NerfFitter`` (a
candidate that replaces the finished model when better: ``lifecycle``; its ``FitReport`` is
fit.json) and ``load_nerf`` (the Renderer protocol)."""
from factory.nerf.config import NerfConfig
from factory.nerf.fit import NerfFitter, fit_scene, resume_fit
from factory.nerf.renderer import NerfRenderer, load_nerf
from factory.nerf.report import FitReport

__all__ = ["FitReport", "NerfConfig", "NerfFitter", "NerfRenderer", "fit_scene", "load_nerf", "resume_fit"]
