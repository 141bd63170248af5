"""The error a user can fix: every command raises it, the command line prints it as one line.

It lives apart from :mod:`controller.cli` (which loads every command) so that a command, or
anything a command uses, can raise it without importing the command line back.
"""
from __future__ import annotations


class UsageError(Exception):
    """A problem with the user's input: printed as one line, exit status 2."""
