"""Renders against exact solutions and other renderers; synthetic leaves from independent engines."""
