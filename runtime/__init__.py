"""What every process of the service runs on, built on the contract in :mod:`interfaces`.

The node loop (validated inputs, staleness, shutdown), systemd's notify protocol, the
subcommand dispatch, command-line option checks, child processes of the launchers, run
folders, config range checks and the Rerun recording (:mod:`runtime.recording`).
Imports :mod:`interfaces` only: ``controller``, ``drivers``, ``sim``, ``bench`` and ``sspql``
build on it.
"""
