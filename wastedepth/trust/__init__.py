"""Who may talk to whom: certificates (:mod:`.certs`), the router's access control generated from
the roles (:mod:`.acl`), and the TLS settings laid over a Zenoh config (:mod:`.secure`);
:mod:`.tls_defaults` holds the names and defaults that ``--help`` needs without ``cryptography``
(the ``secure`` extra).
"""
