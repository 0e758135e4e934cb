"""One module per task; importing this package registers nothing (see ``imle_gym``)."""
