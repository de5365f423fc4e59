"""Build the riapc FMUs into dist/: ``python build_fmu.py [-d DIST]`` (see riapc.fmubuild)."""

from riapc.fmubuild import main

if __name__ == "__main__":
    raise SystemExit(main())
