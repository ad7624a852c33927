from adjointdoc._version import __version__
