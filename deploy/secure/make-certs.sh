#!/usr/bin/env bash
# make-certs.sh OUT NAME [NAME ...]: a certificate authority and one certificate per process for
# a locked cp-hybrid bus (Zenoh TLS with mutual authentication + access control).
#
#   deploy/secure/make-certs.sh certs router sim fusion-main recorder listen agent-1 agent-2
#
# writes OUT/ca.pem and OUT/ca.key (keep ca.key offline), and for each NAME a directory
# OUT/NAME/ with ca.pem, cert.pem, key.pem (TLS) and signing-key.pem, signing-pub.pem (Ed25519,
# for signed messages): the DIR to pass as `--secure OUT/NAME`. The
# certificate's common name is NAME; the router's access-control rules (cp-router --acl-agents,
# cp_schemas/secure.py) match on it, and know these identities:
#   router                the router itself
#   sim                   cp-sim: truth, truth grid, clock, views, the map frame (cp/<s>/map)
#   agent-<id>            cp-agent --station-id <id>: only its own cpm/view keys
#   fusion-<region>       cp-fusion --region <region> (cp-router --acl-regions): that region's grids
#   etsi-bridge           cp-etsi-bridge: the OBU stations' CPMs (cp-router --acl-bridge IDS), reads
#                         every CPM and the map frame
#   recorder, listen      cp-record, cp-listen: read everything, publish nothing
#   replay                cp-replay: publishes every key of the scenario (keep it for test benches)
# Any other NAME gets a certificate but no rule: a locked router denies it everything (warned).
# Every certificate also names localhost, 127.0.0.1 and NAME as hosts, so it can serve a
# listener (the router) under any of those. EC P-256 keys, valid 365 days (CP_CERT_DAYS).
set -euo pipefail
out="${1:?usage: make-certs.sh OUT NAME [NAME ...]}"; shift
[[ $# -gt 0 ]] || { echo "make-certs.sh: name at least one process (router, agent-1, ...)" >&2; exit 2; }
days="${CP_CERT_DAYS:-365}"
mkdir -p "$out"
if [[ ! -f "$out/ca.pem" ]]; then
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days "$days" \
        -subj "/CN=cp-hybrid CA" -keyout "$out/ca.key" -out "$out/ca.pem" 2>/dev/null
    chmod 600 "$out/ca.key"
fi
for name in "$@"; do
    [[ "$name" =~ ^[A-Za-z0-9_.-]+$ ]] || { echo "make-certs.sh: bad name '$name'" >&2; exit 2; }
    [[ "$name" =~ ^(router|sim|etsi-bridge|recorder|listen|replay|agent-[0-9]+|fusion-[A-Za-z0-9_.-]+)$ ]] ||
        echo "make-certs.sh: warning: '$name' is no identity of the access-control rules (see the header): a locked router denies it everything" >&2
    d="$out/$name"; mkdir -p "$d"
    ext="$(mktemp)"
    printf 'subjectAltName=DNS:localhost,IP:127.0.0.1,DNS:%s\nextendedKeyUsage=serverAuth,clientAuth\n' "$name" > "$ext"
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$name" \
        -keyout "$d/key.pem" -out "$d/req.csr" 2>/dev/null
    openssl x509 -req -in "$d/req.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
        -days "$days" -extfile "$ext" -out "$d/cert.pem" 2>/dev/null
    rm -f "$d/req.csr" "$ext"
    cp "$out/ca.pem" "$d/ca.pem"
    chmod 600 "$d/key.pem"
    # the identity's Ed25519 signing key (cp-fusion signs its grids with it, cp_schemas/signing.py);
    # hand signing-pub.pem to whoever verifies (cp-listen / cp-record / cp-log verify --trust-key)
    [[ -f "$d/signing-key.pem" ]] || openssl genpkey -algorithm ed25519 -out "$d/signing-key.pem" 2>/dev/null
    chmod 600 "$d/signing-key.pem"
    openssl pkey -in "$d/signing-key.pem" -pubout -out "$d/signing-pub.pem" 2>/dev/null
    echo "$d"
done
