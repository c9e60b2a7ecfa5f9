"""Sub-commands of the ``soundmap`` CLI, one module each."""
