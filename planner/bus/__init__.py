"""The Zenoh bus: the planner shares a mission's state with monitors and takes their control requests.

Modules: ``keys`` (the key space), ``endpoints`` (the default endpoint, a locator's
syntax and host, loopback), ``auth`` (users, roles, credentials, password files, the
Zenoh access-control policy), ``tls`` (certificate files), ``config`` (``BusConfig``,
its Zenoh settings, opening a session), ``options`` (the ``--zenoh-*`` command-line
options), ``messages`` (the payload models), ``planner_side`` (the planner's publisher,
snapshot and control queryables), ``monitor_side`` (the monitors' subscriber, discovery,
``send_control``), ``state`` (``MissionState``, the one reducer of a mission's state) and
``errors``.
"""
