"""CrushFX entry point: ``python main.py [SCENE.toml] [options]`` (see README.md)."""

import sys

from crushfx.cli import main

if __name__ == "__main__":
    sys.exit(main())
