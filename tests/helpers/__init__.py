"""Helpers shared by the test modules, one module per concern (tests import ``from helpers.x import ...``).

conftest.py keeps the fixtures; no test module imports another test module or conftest.
"""
