"""The presets and variants (YAML data, the files a researcher edits), found with importlib.resources."""
