"""HTTP routers, one per resource, and `ROUTERS`, the one list of them that `server.app` mounts.

The routers take what they share (the store, the clinic, the data directory, the controller) from
`server.deps`, never from a sibling router, so none needs another to be mounted first.
"""

from __future__ import annotations

from .. import stream
from . import (
    audit,
    auth,
    docs,
    estop,
    gains,
    mode,
    normative,
    questionnaires,
    reports,
    safety,
    sessions,
    status,
    subjects,
    tare,
    trials,
    tuning,
    users,
    view,
)

#: Every router of the API, in the order they are mounted. No two routes' paths overlap, so the
#: order decides no request; it is the order of the OpenAPI and of ``/docs``: the status, the
#: clinical session (subjects, sessions, trials, questionnaires, reports), then the tuning
#: dashboard. The web UI is mounted at ``/`` after all of them (`server.app.install_api`): a
#: mount at ``/`` matches every path, so anything after it would never be reached.
ROUTERS = (status.router,
           subjects.router, sessions.router, trials.router, questionnaires.router, reports.router,
           auth.router, users.router, gains.router, tuning.router, mode.router, estop.router, tare.router, audit.router,
           safety.router, stream.router, view.router, normative.router, docs.router)
