"""The bottom layer: geometry, the 8-D action, scene bounds, episode types and file utilities.

Everything in tgm imports from here; nothing here imports the rest of the project (import-linter contract in
``.importlinter``).
"""
