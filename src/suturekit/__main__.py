from suturekit.framework.cli import main

raise SystemExit(main())
