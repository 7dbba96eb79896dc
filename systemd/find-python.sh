#!/bin/sh
# Print the path of the first Python >= 3.11 found; `make` and systemd/install.sh both use it.
#
#   sh systemd/find-python.sh [PYTHON]
#
# With PYTHON (a name on PATH or a path), only that one is tried. Otherwise python3.11,
# python3.12, python3.13, python3.14, then python3, in this order (3.11 first: the version the
# dependencies are tested with); the first that runs and is >= 3.11 wins. The choice is said
# in one line on stderr; when there is none, one line on stderr says what is needed, and the
# exit status is 1. Plain POSIX sh with builtins only, so it runs before anything is set up.
set -u
if [ -n "${1:-}" ]; then
    candidates=$1
else
    candidates="python3.11 python3.12 python3.13 python3.14 python3"
fi
check='import sys; print("%d.%d.%d" % sys.version_info[:3]); sys.exit(sys.version_info < (3, 11))'
for candidate in $candidates; do
    path=$(command -v "$candidate" 2>/dev/null) || continue
    version=$("$path" -c "$check" 2>/dev/null) || continue
    echo "using $path (Python $version)" >&2
    echo "$path"
    exit 0
done
echo "no Python >= 3.11 found (tried: $candidates): install one, or name it" \
    "(make PYTHON=/path/to/python3.X, install.sh --python /path/to/python3.X)" >&2
exit 1
