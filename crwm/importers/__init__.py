"""Importers that turn other projects' data formats into crwm tables."""
