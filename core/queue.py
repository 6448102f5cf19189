"""Publishing to the broker and the broker's configuration, shared by the API (which
enqueues) and the workers (which consume): broker from the settings, no result backend,
long-task safety.

Redis is only the broker. Nothing waits on a task result (there is no backend),
and every task is idempotent so ``acks_late`` + ``reject_on_worker_lost`` can
hand a killed worker's task to another one. Tasks are named, not imported
(``send_task("panoplan.stage", ...)``), so publishing needs none of the worker's code.
"""

from __future__ import annotations

from celery import Celery

from core.config import Settings, get_settings


def ensure_broker_dirs(settings: Settings) -> None:
    if settings.embedded_broker:
        for sub in ("queue", "processed", "control"):
            (settings.broker_dir / sub).mkdir(parents=True, exist_ok=True)


def broker_options(settings: Settings) -> dict:
    if settings.embedded_broker:
        folder = settings.broker_dir
        return {
            "data_folder_in": str(folder / "queue"),
            "data_folder_out": str(folder / "queue"),
            "processed_folder": str(folder / "processed"),
            "store_processed": False,
            "control_folder": str(folder / "control"),
            # Why: the default 1 s poll would add up to a second to every stage hand-over.
            "polling_interval": 0.1,
        }
    return {
        # Why: Redis redelivers an unacked task after this; far above the longest stage.
        "visibility_timeout": settings.visibility_timeout_s,
        "socket_timeout": 10,
        "socket_connect_timeout": 5,
        "retry_on_timeout": True,
    }


def make_celery(settings: Settings | None = None) -> Celery:
    settings = settings or get_settings()
    app = Celery("panoplan", broker=settings.resolved_broker_url, include=["worker.tasks"])
    app.conf.update(
        broker_transport_options=broker_options(settings),
        broker_connection_retry_on_startup=True,
        broker_connection_max_retries=None,  # keep trying through a Redis restart
        task_ignore_result=True,
        result_backend=None,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_soft_time_limit=settings.stage_soft_time_limit_s,
        task_time_limit=settings.stage_hard_time_limit_s,
        task_serializer="json",
        accept_content=["json"],
        task_publish_retry=True,
        task_publish_retry_policy={
            "max_retries": 5,
            "interval_start": 0.2,
            "interval_step": 0.5,
            "interval_max": 2.0,
        },
        worker_hijack_root_logger=False,
        worker_send_task_events=False,
        task_default_queue="panoplan",
        broker_heartbeat=0,
        # A task running when Redis goes away finishes its stage; its next step is
        # published once Redis is back (or re-dispatched by the reconciler).
        worker_cancel_long_running_tasks_on_connection_loss=False,
    )
    return app
