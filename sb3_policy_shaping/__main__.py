import sys

from sb3_policy_shaping.cli import main

sys.exit(main())
