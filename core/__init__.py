"""The service's core, which the API (``api/``) and the workers (``worker/``) both build on
and which depends on neither: settings (``config``), the job records and their states
(``db``, ``states``), the job flow (``flow``: dispatch, verification fan-out, reconciling),
publishing to the broker (``queue``), the job record as clients see it (``jobs``) and the
webhook address rules (``webhooks``)."""
