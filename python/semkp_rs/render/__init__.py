"""Headless rendering of meshes and synthetic BOP datasets (the ``render`` extra: moderngl + EGL)."""

from semkp_rs.render.renderer import Light, Renderer, RenderOutput

__all__ = ["Light", "RenderOutput", "Renderer"]
