"""The viser web UI: a pick's scene, pose candidates and grasps, driven from the browser.

``flowgrasp view`` builds the configured scene, runs perception and grasp planning, and
serves the result; the page's buttons run the pipeline again through a
:class:`~flowgrasp.view.controller.ViewController`. The pipeline fills
:mod:`flowgrasp.view.snapshot` types (and, for a tracked sequence, :mod:`flowgrasp.view.
tracked` ones: each frame's scene and tracks); :class:`~flowgrasp.view.app.ViewerApp`
draws them.

Light on import: viser loads when :func:`run` (or ``flowgrasp.view.app``) is used.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable

from flowgrasp.options import check_host
from flowgrasp.view.config import ViewConfig
from flowgrasp.view.controller import ViewController

__all__ = ["ViewConfig", "ViewController", "run"]

_DEFAULT_CONTROLLER = "flowgrasp.pick_controller"


def _default_controller_factory() -> Callable[[ViewConfig], ViewController]:
    try:
        module = importlib.import_module(_DEFAULT_CONTROLLER)
    except ModuleNotFoundError as exc:
        if exc.name != _DEFAULT_CONTROLLER:
            raise
        raise RuntimeError(
            f"{_DEFAULT_CONTROLLER} is missing: flowgrasp view needs its make_controller(cfg) "
            "-> ViewController (or pass controller_factory= to run())"
        ) from exc
    return module.make_controller


def run(
    cfg: ViewConfig, controller_factory: Callable[[ViewConfig], ViewController] | None = None
) -> int:
    """Serve the UI on the ready scene of ``cfg`` until interrupted; returns an exit code.

    ``controller_factory(cfg)`` builds the pipeline behind the buttons; None uses
    ``flowgrasp.pick_controller.make_controller``.
    """
    from envs.categories import get_category
    from flowgrasp.view.app import ViewerApp

    # Before the controller loads a model and builds a scene: fail in a second, not a minute.
    check_host(cfg.host)
    if cfg.category is not None:
        get_category(cfg.category)
    factory = controller_factory or _default_controller_factory()
    app = ViewerApp(factory(cfg), cfg=cfg)
    try:
        print(f"flowgrasp view: serving on {app.url} (port {app.port})", flush=True)
        app.prepare()
        app.wait_idle(timeout=None)
        if app.last_error is not None:
            print(f"flowgrasp view: the ready scene failed: {app.last_error}", flush=True)
            if not cfg.serve:
                return 1
        elif cfg.export is not None:
            print(f"flowgrasp view: wrote {app.export_html(cfg.export)}", flush=True)
        while cfg.serve:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        app.close()
    return 0
