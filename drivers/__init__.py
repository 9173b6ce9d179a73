"""Drivers: one interface per role (:mod:`drivers.base`), chosen by ``kind``
(:mod:`drivers.registry`)."""
