"""Control: the ABSMC, its gains, adaptation, allocation, command filter and references.

Pure functions over arrays (paper eq. 13-40); imports only `octo_core`."""
