"""A fleet that learns together: controllers share the transitions they learn from over Zenoh.

A transition one robot saw is evidence for every robot in the same kind of world, and SSPQL's
learned model is made of such counts. Each member of a fleet (:class:`FleetConfig`) publishes
the transitions it journals, batched (:mod:`.messages`), under its own robot-scoped key
(:mod:`.keys`), and absorbs the other members' through its learners' own update path, so their
counts enter its model and, by that replay, its Q-values (:mod:`.member`). What it absorbed is
kept in a ledger beside its learners (:mod:`.ledger`): a restart resumes with the fleet's
knowledge and nothing is counted twice; a member that joins late catches up from the others'
snapshots of counts. Only members' credentials may publish transitions (:mod:`.acl`).

Import from the modules (``controller.fleet.config``, ``.member``, ...): the package itself
imports nothing, so a node that only reads the deployment file (a driver, ``sspql config
check``) does not pay for the member's imports.
"""
