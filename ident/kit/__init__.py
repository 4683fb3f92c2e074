"""What ``ident`` and ``daq`` share beside the numerics, each piece light to import.

- :mod:`~ident.kit.clikit`: the commands' parser, verbosity, exit statuses, JSON output;
- :mod:`~ident.kit.atomic`: every file the tools write, written atomically;
- :mod:`~ident.kit.paths`: outputs checked against inputs before anything is opened;
- :mod:`~ident.kit.settings`: TOML file, ``DYNID_*`` environment and flags in precedence;
- :mod:`~ident.kit.tables`: the one text table formatter;
- :mod:`~ident.kit.lazy`: a package's lazily imported public names.
"""
