"""Options of ``flowgrasp view``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass
class ViewConfig:
    """Serve the viser web UI on a ready scene (perception and grasp planning already run)."""

    host: str = "127.0.0.1"
    """Interface to bind: this computer only by default; 0.0.0.0 opens the UI to the network."""
    port: int = 8080
    """Port to try first; if taken, the next free one is used (the page prints which)."""
    seed: int = 0
    """Seed of the first scene."""
    category: str | None = None
    """Category of the objects of the first scene; None mixes categories."""
    objects: int = 3
    """Number of objects in the first scene."""
    num_candidates: int = 50
    """Pose candidates per object (the panel's slider starts here)."""
    export: Path | None = None
    """If set, also write the ready scene to this standalone HTML file."""
    export_dir: Path = Path("runs/view")
    """Folder where the page's Export button writes standalone HTML files."""
    serve: bool = True
    """Serve until interrupted; --no-serve exits once the scene is ready (and exported)."""
