"""Deprecated: ``python -m ocp.cli`` is ``hybridlap ocp`` (removed in 0.3)."""

if __name__ == "__main__":
    import sys
    import warnings

    warnings.warn("'python -m ocp.cli' is deprecated; use 'hybridlap ocp'",
                  DeprecationWarning, stacklevel=1)
    from hybridlap.cli.app import main

    sys.exit(main(["ocp", *sys.argv[1:]]))
