"""The bundled configuration files, installed as the package ``infotrack.configs``.

Nothing to import here: ``infotrack.bundled`` finds the files through ``importlib.resources``.
"""
