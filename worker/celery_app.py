"""The workers' Celery application (configured by ``core.queue``) and its start-up hooks."""

from __future__ import annotations

from celery import signals

from core.config import get_settings
from core.queue import ensure_broker_dirs, make_celery

celery_app = make_celery()


@signals.celeryd_init.connect
def _prepare(**_kwargs) -> None:
    settings = get_settings()
    ensure_broker_dirs(settings)
    # Import the pipeline and the libraries its stages import when they first run (OpenCV,
    # GTSAM, ONNX Runtime, the drawing's PDF and DXF writers: seconds in all) once, before
    # the pool forks: each stage runs in a child forked from a pool process
    # (worker.isolate), so anything imported there would be imported again by every stage.
    import ezdxf  # noqa: F401
    import fpdf  # noqa: F401
    import onnxruntime  # noqa: F401
    from PIL import Image, ImageDraw, ImageFont  # noqa: F401

    import pipeline.layout_model  # noqa: F401
    import pipeline.run  # noqa: F401
