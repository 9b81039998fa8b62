"""Fast pure-PyTorch NeRF per scene: ``fit_scene`` / ``resume_fit`` (a candidate that replaces
the finished model when better: ``lifecycle``) and ``load_nerf`` (the Renderer protocol)."""
from factory.nerf.config import NerfConfig
from factory.nerf.fit import fit_scene, resume_fit
from factory.nerf.renderer import NerfRenderer, load_nerf

__all__ = ["NerfConfig", "NerfRenderer", "fit_scene", "load_nerf", "resume_fit"]
