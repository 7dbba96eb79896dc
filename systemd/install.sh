#!/usr/bin/env bash
# Install the SSPQL service on a robot: a virtual environment under /opt/sspql, the
# deployment and Zenoh files under /etc/sspql (never overwriting edited ones), the systemd
# units, then daemon-reload. Run as root from a checkout; --dry-run prints every command
# instead of running it. Nothing is enabled or started: the last lines say how.
#
#   sudo systemd/install.sh [--dry-run] [--prefix DIR] [--config-dir DIR] [--unit-dir DIR]
#                           [--python PYTHON]
set -euo pipefail

source_dir="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
prefix=/opt/sspql
config_dir=/etc/sspql
unit_dir=/etc/systemd/system
python=python3.11
dry_run=0

usage() { sed -n '2,8p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }

while (($#)); do
    case "$1" in
        --dry-run) dry_run=1 ;;
        --prefix) prefix="$2"; shift ;;
        --config-dir) config_dir="$2"; shift ;;
        --unit-dir) unit_dir="$2"; shift ;;
        --python) python="$2"; shift ;;
        -h|--help) usage; exit 0 ;;
        *) echo "install.sh: unknown option $1" >&2; usage >&2; exit 2 ;;
    esac
    shift
done

# Print a command (shell-quoted), then run it unless --dry-run.
run() {
    printf '%q ' "$@"; printf '\n'
    if ((!dry_run)); then "$@"; fi
}

# Copy a file unless the destination exists (an operator may have edited it).
install_once() {
    local mode="$1" source="$2" target="$3"
    if [[ -e "$target" ]]; then
        echo "# keeping existing $target"
    else
        run install -D -m "$mode" "$source" "$target"
    fi
}

if ((!dry_run)) && [[ $EUID -ne 0 ]]; then
    echo "install.sh: run as root (or pass --dry-run to see what it would do)" >&2
    exit 1
fi

echo "# 1. virtual environment in $prefix/venv"
run "$python" -m venv "$prefix/venv"
run "$prefix/venv/bin/python" -m pip install --quiet --upgrade pip
run "$prefix/venv/bin/python" -m pip install --quiet "$source_dir"

echo "# 2. configuration in $config_dir (credentials readable by root only)"
install_once 0644 "$source_dir/config/robot.toml" "$config_dir/robot.toml"
for file in "$source_dir"/config/zenoh/*.json5; do
    install_once 0644 "$file" "$config_dir/zenoh/$(basename "$file")"
done
for file in "$source_dir"/config/zenoh/acl/*.json5; do
    install_once 0600 "$file" "$config_dir/zenoh/acl/$(basename "$file")"
done
install_once 0600 "$source_dir/config/zenoh/credentials.example.txt" \
    "$config_dir/zenoh/credentials.txt"

echo "# 3. systemd units in $unit_dir"
units=(sspql.target sspql-controller.service "sspql-driver@.service")
for unit in "${units[@]}"; do
    run install -D -m 0644 "$source_dir/systemd/$unit" "$unit_dir/$unit"
done
for dropin in "$source_dir"/systemd/*.service.d/*.conf; do
    relative="${dropin#"$source_dir/systemd/"}"
    run install -D -m 0644 "$dropin" "$unit_dir/$relative"
done
if [[ "$prefix" != /opt/sspql || "$config_dir" != /etc/sspql ]]; then
    run sed -i -e "s#/opt/sspql#$prefix#g" -e "s#/etc/sspql#$config_dir#g" \
        "$unit_dir/sspql-controller.service" "$unit_dir/sspql-driver@.service"
fi
run systemctl daemon-reload

echo "# 4. check the deployment file"
run "$prefix/venv/bin/sspql" config check "$config_dir/robot.toml"

cat <<EOF
# Installed. Edit $config_dir/robot.toml (and the Zenoh credentials), then:
#   systemctl enable --now sspql.target
#   systemctl status 'sspql-*'        journalctl -u sspql-controller -f
#   sspql state show /var/lib/sspql   (the learned state)
EOF
