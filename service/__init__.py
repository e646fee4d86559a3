"""catplan's REST service: the FastAPI app, the durable job queue in the database, and the worker processes.

The planner (``planner/``) does the solving and knows nothing of this package; here live the HTTP surface
(:mod:`service.http.app`), the settings (:mod:`service.settings`), the tables and all data access
(:mod:`service.jobs.tables`, :mod:`service.jobs.store`), and the processes that solve queued jobs
(:mod:`service.runtime.worker`, :mod:`service.runtime.supervisor`, :mod:`service.runtime.server`).
"""
