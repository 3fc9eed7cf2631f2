#!/bin/sh
# Makes the fleet's certificates for mutual TLS over Zenoh (deploy/zenoh/*.json5):
# a CA, one certificate per robot (server and client use, with the robot's host names
# and addresses as subject alternative names) and one per operator client (client use,
# named by its common name, which the robots' access control checks).
#
#   deploy/zenoh/make-certs.sh DIR ca
#   deploy/zenoh/make-certs.sh DIR robot NAME HOST_OR_IP [HOST_OR_IP ...]
#   deploy/zenoh/make-certs.sh DIR client COMMON_NAME
#
# writes DIR/ca.pem + ca.key, DIR/NAME.pem + NAME.key. Keys are ECDSA P-256 in PKCS#8,
# valid 825 days. Keep ca.key off the robots. Needs openssl (1.1.1 or later).
set -eu
usage() { echo "usage: $0 DIR ca | DIR robot NAME HOST_OR_IP... | DIR client COMMON_NAME" >&2; exit 2; }
[ $# -ge 2 ] || usage
dir=$1; what=$2; shift 2
mkdir -p "$dir"
days=825
key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; chmod 600 "$1"; }
case $what in
ca)
    [ $# -eq 0 ] || usage
    key "$dir/ca.key"
    openssl req -x509 -new -key "$dir/ca.key" -sha256 -days "$days" -subj "/CN=wmr fleet CA" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -out "$dir/ca.pem"
    ;;
robot|client)
    [ $# -ge 1 ] || usage
    name=$1; shift
    [ -f "$dir/ca.pem" ] && [ -f "$dir/ca.key" ] || { echo "$0: $dir/ca.pem and ca.key first ($0 $dir ca)" >&2; exit 2; }
    ext=$(mktemp)
    trap 'rm -f "$ext" "$dir/$name.csr"' EXIT
    {
        echo "basicConstraints=critical,CA:FALSE"
        echo "keyUsage=critical,digitalSignature"
        if [ "$what" = robot ]; then
            [ $# -ge 1 ] || usage
            echo "extendedKeyUsage=serverAuth,clientAuth"
            san=""
            for h in "$@"; do
                case $h in
                *[!0-9.]*) san="$san${san:+,}DNS:$h" ;;
                *) san="$san${san:+,}IP:$h" ;;
                esac
            done
            echo "subjectAltName=$san"
        else
            [ $# -eq 0 ] || usage
            echo "extendedKeyUsage=clientAuth"
            echo "subjectAltName=DNS:$name"
        fi
    } >"$ext"
    key "$dir/$name.key"
    openssl req -new -key "$dir/$name.key" -subj "/CN=$name" -out "$dir/$name.csr"
    openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
        -days "$days" -sha256 -extfile "$ext" -out "$dir/$name.pem" 2>/dev/null
    ;;
*) usage ;;
esac
echo "$0: wrote $dir/${name:-ca}.pem"
