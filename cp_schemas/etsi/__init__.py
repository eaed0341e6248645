"""The wire contract in its standard form: ETSI TS 103 324 V2.1.1 CPMs in UPER, converted
field by field with the map frame's WGS84 origin (docs/etsi-cpm.md). Compiled from the user's
own copy of ETSI's ASN.1 (``asn1.load``); the project ships none of it."""
