#!/usr/bin/env bash
# Install the SSPQL service on a robot: a virtual environment under /opt/sspql with the
# project built from this checkout, the deployment and Zenoh files under /etc/sspql (never
# overwriting edited ones), the systemd units, daemon-reload, and a check of the installed
# deployment file. Run as root from a checkout. Nothing is enabled or started: the last lines
# say how.
#
#   sudo systemd/install.sh [--dry-run] [--uninstall [--purge]] [--root DIR] [--prefix DIR]
#                           [--config-dir DIR] [--unit-dir DIR] [--python PYTHON]
#
#   --dry-run     print every command instead of running it (the very list a real run runs)
#   --uninstall   stop the service and remove what installing put there: the units, the
#                 venv, the configuration files still as installed (edited ones are kept,
#                 and named); the learned state (/var/lib/sspql) is kept. Give the same
#                 --prefix, --config-dir and --unit-dir as when installing.
#   --purge       with --uninstall: remove the edited configuration files and the learned
#                 state too
#   --root DIR    install into DIR as if it were / (a staging tree, a test): root is not
#                 needed and systemctl is not called; the venv runs from DIR only
#   --python PY   build the venv with PY (default: the first Python >= 3.11 found, see
#                 systemd/find-python.sh)
set -euo pipefail

source_dir="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
prefix=/opt/sspql
config_dir=/etc/sspql
unit_dir=/etc/systemd/system
state_dir=/var/lib/sspql  # the units' StateDirectory=sspql (robot.toml's state.dir)
root=""
python=""
dry_run=0
uninstall=0
purge=0

usage() { sed -n '2,21p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }

while (($#)); do
    case "$1" in
        --dry-run) dry_run=1 ;;
        --uninstall) uninstall=1 ;;
        --purge) purge=1 ;;
        --root) root="${2%/}"; shift ;;
        --prefix) prefix="$2"; shift ;;
        --config-dir) config_dir="$2"; shift ;;
        --unit-dir) unit_dir="$2"; shift ;;
        --python) python="$2"; shift ;;
        -h|--help) usage; exit 0 ;;
        *) echo "install.sh: unknown option $1" >&2; usage >&2; exit 2 ;;
    esac
    shift
done
if ((purge && !uninstall)); then
    echo "install.sh: --purge goes with --uninstall" >&2
    exit 2
fi
if ((!dry_run)) && [[ -z "$root" && $EUID -ne 0 ]]; then
    echo "install.sh: run as root (or pass --dry-run to see what it would do)" >&2
    exit 1
fi

venv="$root$prefix/venv"
driver_units=()
for dropin_dir in "$source_dir"/systemd/sspql-driver@*.service.d; do
    driver_units+=("$(basename "${dropin_dir%.d}")")
done

# Print a command (shell-quoted), then run it unless --dry-run.
run() {
    printf '%q ' "$@"; printf '\n'
    if ((!dry_run)); then "$@"; fi
}

# systemctl acts on the running system: not on a --root tree.
run_systemctl() {
    if [[ -n "$root" ]]; then
        echo "# not with --root: systemctl $*"
    else
        run systemctl "$@"
    fi
}

# ---------------------------------------------------------------------------------- the plan
# The one description of an installation: installing runs its steps in order (do_KIND),
# --dry-run prints the same commands, --uninstall undoes them in reverse order (undo_KIND).
# Targets are the installed paths; --root is added where files are touched.
plan() {
    step note "1. virtual environment in $prefix/venv with this checkout in it"
    step dir 0755 "$prefix"
    step venv "$prefix/venv"
    step pip install --quiet --upgrade pip
    step pip install --quiet "$source_dir"

    step note "2. configuration in $config_dir (credentials readable by root only)"
    step dir 0755 "$config_dir"
    step dir 0755 "$config_dir/zenoh"
    step dir 0700 "$config_dir/zenoh/acl"
    step config 0644 "$source_dir/config/robot.toml" "$config_dir/robot.toml"
    local file
    for file in "$source_dir"/config/zenoh/*.json5; do
        step config 0644 "$file" "$config_dir/zenoh/$(basename "$file")"
    done
    for file in "$source_dir"/config/zenoh/acl/*.json5; do
        step config 0600 "$file" "$config_dir/zenoh/acl/$(basename "$file")"
    done
    step config 0600 "$source_dir/config/zenoh/credentials.example.txt" \
        "$config_dir/zenoh/credentials.txt"

    step note "3. systemd units in $unit_dir"
    local unit dropin
    for unit in sspql.target sspql-controller.service "sspql-driver@.service"; do
        step unit "$source_dir/systemd/$unit" "$unit_dir/$unit"
    done
    for unit in "${driver_units[@]}"; do
        step dir 0755 "$unit_dir/$unit.d"
        for dropin in "$source_dir/systemd/$unit.d"/*.conf; do
            step unit "$dropin" "$unit_dir/$unit.d/$(basename "$dropin")"
        done
    done
    if [[ "$prefix" != /opt/sspql || "$config_dir" != /etc/sspql ]]; then
        step paths "$unit_dir/sspql-controller.service" "$unit_dir/sspql-driver@.service"
    fi
    step systemd
    step state "$state_dir"
    step note "4. check the installed deployment file"
    step check "$config_dir/robot.toml"
}

steps=()
step() { steps+=("$(printf '%q ' "$@")"); }

do_note() { echo "# $1"; }
undo_note() { :; }

# Create a directory (no-op if it exists) / remove it if it is empty.
do_dir() { run install -d -m "$1" "$root$2"; }
undo_dir() { if [[ -d "$root$2" ]]; then run rmdir --ignore-fail-on-non-empty "$root$2"; fi; }

# A venv already there is kept (an upgrade reinstalls the project into it).
do_venv() {
    if [[ -x "$root$1/bin/python" ]]; then
        echo "# keeping the existing venv $root$1"
    else
        run "$python" -m venv "$root$1"
    fi
}
undo_venv() { if [[ -e "$root$1" ]]; then run rm -rf "$root$1"; fi; }

do_pip() { run "$venv/bin/python" -m pip "$@"; }
undo_pip() { :; }  # the venv goes as a whole

# A configuration file is installed once (an operator may have edited it) and removed only
# while it is as installed, unless --purge.
do_config() {
    local mode="$1" source="$2" target="$root$3"
    if [[ -e "$target" ]]; then
        echo "# keeping existing $target"
    else
        run install -m "$mode" "$source" "$target"
    fi
}
undo_config() {
    local source="$2" target="$root$3"
    if [[ ! -e "$target" ]]; then
        return 0
    elif ((purge)) || cmp -s "$source" "$target"; then
        run rm -f "$target"
    else
        echo "# keeping edited $target (--purge removes it)"
    fi
}

do_unit() { run install -D -m 0644 "$1" "$root$2"; }
undo_unit() { if [[ -e "$root$2" ]]; then run rm -f "$root$2"; fi; }

do_paths() {
    local file targets=()
    for file in "$@"; do targets+=("$root$file"); done
    run sed -i -e "s#/opt/sspql#$prefix#g" -e "s#/etc/sspql#$config_dir#g" "${targets[@]}"
}
undo_paths() { :; }  # the units go

do_systemd() { run_systemctl daemon-reload; }
undo_systemd() {  # stop and disable before the units go (daemon-reload follows at the end)
    run_systemctl disable --now sspql.target sspql-controller.service "${driver_units[@]}" \
        || echo "# (nothing to stop)"
}

do_state() { echo "# the learned state goes to $root$1 (systemd creates it on first start)"; }
undo_state() {
    if ((purge)); then
        # DynamicUser keeps it in /var/lib/private/sspql behind a /var/lib/sspql link
        run rm -rf "$root$1" "$root/var/lib/private/$(basename "$1")"
    else
        echo "# keeping the learned state in $root$1 (--purge removes it)"
    fi
}

do_check() { run "$venv/bin/sspql" config check "$root$1"; }
undo_check() { :; }

# ----------------------------------------------------------------------------------- running
plan
if ((uninstall)); then
    echo "# uninstalling: units, $root$prefix, unedited files of $root$config_dir"
    for ((i = ${#steps[@]} - 1; i >= 0; i--)); do
        eval "undo_${steps[i]}"
    done
    run_systemctl daemon-reload
    echo "# Uninstalled."
    exit 0
fi

python="$(sh "$source_dir/systemd/find-python.sh" "$python")"
for entry in "${steps[@]}"; do
    eval "do_$entry"
done

cat <<EOF
# Installed. Edit $root$config_dir/robot.toml (and the Zenoh credentials), then:
#   sspql config check --devices $config_dir/robot.toml   (are the CAN bus, sonar, camera there?)
#   systemctl enable --now sspql.target
#   systemctl status 'sspql-*'        journalctl -u sspql-controller -f
#   sspql state show $state_dir   (the learned state)
# Uninstall: systemd/install.sh --uninstall (keeps the learned state; --purge removes it)
EOF
