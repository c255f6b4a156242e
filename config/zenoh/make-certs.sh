#!/bin/sh
# A private CA and the vehicle's TLS certificate for config/zenoh/vehicle.json5, with
# openssl only (no sinsd needed). Usage: make-certs.sh DIR HOSTNAME [IP]
#   DIR       where to write ca.pem, ca-key.pem, vehicle.pem, vehicle-key.pem
#   HOSTNAME  the name the ground station connects to (tls/HOSTNAME:7447)
#   IP        optionally, the vehicle's address as well
# Copy ca.pem to the ground station; keep ca-key.pem offline; vehicle-key.pem stays on the
# vehicle, readable by the daemon's user only.
set -eu
dir=${1:?usage: make-certs.sh DIR HOSTNAME [IP]}
host=${2:?usage: make-certs.sh DIR HOSTNAME [IP]}
san="DNS:$host"
if [ $# -ge 3 ]; then san="$san,IP:$3"; fi
mkdir -p "$dir"
cd "$dir"
umask 077
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 3650 \
  -subj "/CN=sinsd CA" -keyout ca-key.pem -out ca.pem \
  -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
  -addext "keyUsage=critical,keyCertSign,cRLSign"
openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
  -subj "/CN=$host" -keyout vehicle-key.pem -out vehicle.csr
printf 'subjectAltName=%s\nbasicConstraints=critical,CA:FALSE\nextendedKeyUsage=serverAuth\n' \
  "$san" > vehicle.ext
openssl x509 -req -in vehicle.csr -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days 825 \
  -extfile vehicle.ext -out vehicle.pem
rm -f vehicle.csr vehicle.ext ca.srl
chmod 644 ca.pem vehicle.pem
echo "wrote $dir/ca.pem $dir/vehicle.pem $dir/vehicle-key.pem (and the CA key $dir/ca-key.pem)"
