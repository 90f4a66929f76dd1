"""The edge of every command: key=value arguments, a user's fault as one `error:` line and exit status 2, the output
folder's checks, and stop signals."""
