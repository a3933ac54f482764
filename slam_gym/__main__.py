from slam_gym.cli import main

raise SystemExit(main())
