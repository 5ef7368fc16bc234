"""``python -m deepfusenet.runtime``: the robot runtime's command line."""

from deepfusenet.runtime.vegetation_runtime import main

raise SystemExit(main())
