"""What the tests share that is not a fixture (``conftest.py`` holds the fixtures): waiting
with a deadline, child processes that end with the test, test-side Zenoh peers, example
learning models, fleet members and their router. Not test modules: pytest collects nothing
here.
"""
