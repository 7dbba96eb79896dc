"""The contract between nodes: typed messages, key expressions, Zenoh session set-up, clocks.

Imports nothing of ours: every other package builds on this one.
"""
