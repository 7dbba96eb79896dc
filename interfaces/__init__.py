"""The contract between nodes: typed messages, key expressions, their encoding on the wire
and Zenoh session set-up.

Imports nothing of ours: every other package builds on this one. What runs a node (its loop,
notify, recording, the command line) is in :mod:`runtime`.
"""
