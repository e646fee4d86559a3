"""catplan's REST service: the FastAPI app, the durable job queue in the database, and the worker processes.

The planner (``planner/``) does the solving and knows nothing of this package. The service is three
layers whose imports point one way (docs/design.md §6.6; ``tests/test_service_layers.py`` checks it):

- :mod:`service.http`: the FastAPI app, routes per resource, dependencies, middleware, RFC 9457 errors,
  the public schemas and the OpenAPI document;
- :mod:`service.jobs`: the tables, engines and migrations, the store (the durable queue and all data
  access), the job statuses and the use cases the routes call;
- :mod:`service.runtime`: the processes: the server (uvicorn), the supervisor and its workers, and the
  ``catplan`` console script.

``http`` and ``runtime`` both use ``jobs``; ``runtime`` also builds the app. :mod:`service.settings`, read
by all three, imports none of them.
"""
