# Start a throwaway PostgreSQL cluster for the database tests and export its URL.
# Usage: `source tools/ci_postgres.sh` (sets FPSTATION_TEST_POSTGRES_URL) or run it to print the export line.
#
# Installs Debian's `postgresql` package when no server binaries are found (needs root and apt-get),
# creates a cluster in a temporary folder owned by the `postgres` user (or the current user when not
# root), listens only on a unix socket in that folder, and stops it when the sourcing shell exits.
# Stop it by hand with: pg_ctl -D "$FPSTATION_PG_DIR/data" stop

_fp_pg_main() {
    local bindir=""
    _fp_find_bindir() {
        local d
        for d in /usr/lib/postgresql/*/bin; do
            [ -x "$d/initdb" ] && bindir="$d"
        done
        if [ -z "$bindir" ] && command -v initdb >/dev/null 2>&1; then
            bindir="$(dirname "$(command -v initdb)")"
        fi
    }
    _fp_find_bindir
    if [ -z "$bindir" ]; then
        if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
            echo "[ci_postgres] installing Debian's postgresql package" >&2
            DEBIAN_FRONTEND=noninteractive apt-get update -qq >&2 &&
                DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >&2 || {
                echo "[ci_postgres] error: apt-get install postgresql failed" >&2; return 1; }
            _fp_find_bindir
        fi
        if [ -z "$bindir" ]; then
            echo "[ci_postgres] error: no PostgreSQL server found and it cannot be installed here" \
                 "(run as root on Debian, or install postgresql yourself)" >&2
            return 1
        fi
    fi

    local run_as=()
    local owner
    owner="$(id -un)"
    if [ "$(id -u)" = 0 ]; then
        id postgres >/dev/null 2>&1 || useradd --system --no-create-home postgres
        owner=postgres
        run_as=(runuser -u postgres --)
    fi

    local dir
    dir="$(mktemp -d /tmp/fpstation-pg.XXXXXX)" || return 1
    chown "$owner" "$dir"
    chmod 700 "$dir"
    "${run_as[@]}" "$bindir/initdb" -D "$dir/data" -U fpstation --auth=trust -E UTF8 \
        --no-sync >"$dir/initdb.log" 2>&1 || {
        echo "[ci_postgres] error: initdb failed, see $dir/initdb.log" >&2; return 1; }
    "${run_as[@]}" "$bindir/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w \
        -o "-k $dir -c listen_addresses='' -c fsync=off -c max_connections=50" start >/dev/null || {
        echo "[ci_postgres] error: the server did not start, see $dir/server.log" >&2; return 1; }
    "${run_as[@]}" "$bindir/createdb" -h "$dir" -U fpstation fpstation_test || {
        echo "[ci_postgres] error: createdb failed" >&2; return 1; }

    FPSTATION_PG_DIR="$dir"
    FPSTATION_PG_BINDIR="$bindir"
    FPSTATION_TEST_POSTGRES_URL="postgresql+psycopg://fpstation@/fpstation_test?host=$dir"
    export FPSTATION_PG_DIR FPSTATION_PG_BINDIR FPSTATION_TEST_POSTGRES_URL
    echo "export FPSTATION_TEST_POSTGRES_URL='$FPSTATION_TEST_POSTGRES_URL'"
}

_fp_pg_stop() {
    if [ -n "${FPSTATION_PG_DIR:-}" ] && [ -d "$FPSTATION_PG_DIR/data" ]; then
        if [ "$(id -u)" = 0 ]; then
            runuser -u postgres -- "$FPSTATION_PG_BINDIR/pg_ctl" -D "$FPSTATION_PG_DIR/data" -m fast stop >/dev/null 2>&1
        else
            "$FPSTATION_PG_BINDIR/pg_ctl" -D "$FPSTATION_PG_DIR/data" -m fast stop >/dev/null 2>&1
        fi
        rm -rf "$FPSTATION_PG_DIR"
    fi
}

if _fp_pg_main; then
    # When sourced, stop the cluster as the shell exits; when executed, leave it running.
    if [ "${BASH_SOURCE[0]}" != "$0" ]; then
        trap _fp_pg_stop EXIT
    fi
else
    [ "${BASH_SOURCE[0]}" != "$0" ] && return 1 || exit 1
fi
