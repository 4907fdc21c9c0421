from acr_actor.cli import main

raise SystemExit(main())
