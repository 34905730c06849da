"""Deprecated: ``python -m studies.batch`` is ``hybridlap batch`` (removed in 0.3)."""

if __name__ == "__main__":
    import sys
    import warnings

    warnings.warn("'python -m studies.batch' is deprecated; use 'hybridlap batch'",
                  DeprecationWarning, stacklevel=1)
    from hybridlap.cli.app import main

    sys.exit(main(["batch", *sys.argv[1:]]))
