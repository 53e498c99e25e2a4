import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
