"""The ``sspql`` console command: one entry point with a subcommand per process and job."""
