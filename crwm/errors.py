"""The one exception hierarchy: every message names the input, what is wrong and how to fix it."""

from __future__ import annotations


class CRWMError(Exception):
    """Base class of every error crwm raises on purpose."""


class InputError(CRWMError, ValueError):
    """An argument, file or name given by the user is malformed or unknown."""


class DatasetError(CRWMError, ValueError):
    """A step or macro table does not follow the dataset schema."""


class ArtifactError(CRWMError, ValueError):
    """A CRWM artifact is missing, malformed or inconsistent."""


class SandboxError(CRWMError):
    """Reward code could not be compiled or run safely."""
