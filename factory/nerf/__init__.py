"""Fast pure-PyTorch NeRF per scene: ``fit_scene`` and ``load_nerf`` (the Renderer protocol)."""
from factory.nerf.config import NerfConfig
from factory.nerf.fit import fit_scene
from factory.nerf.renderer import NerfRenderer, load_nerf

__all__ = ["NerfConfig", "NerfRenderer", "fit_scene", "load_nerf"]
