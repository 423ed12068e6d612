"""One contract suite per store protocol, each run against both implementations: the embedded
one and the one in a real redis-server (started by the test, ``tests.helpers.servers``)."""
