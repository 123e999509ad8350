"""The Zenoh sessions (`zenoh_io`) and the secure fleet mode's TLS and access control (`secure`).

The only place besides the node modules and the launcher's tools that opens sessions.
"""
