"""catplan's REST service: the FastAPI app, the durable job queue in the database, and the worker processes.

The planner (``planner/``) does the solving and knows nothing of this package; here live the HTTP surface
(:mod:`service.app`), the settings (:mod:`service.settings`), the tables and all data access
(:mod:`service.tables`, :mod:`service.store`), and the processes that solve queued jobs
(:mod:`service.worker`, :mod:`service.supervisor`, :mod:`service.server`).
"""
