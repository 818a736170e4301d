"""The driver-state scenario suite (``hmvfas scenarios``): synthetic driver-state traces
(:mod:`~control.suite.driver`), the named scenarios and their expectations (:mod:`~control.suite.catalogue`),
running and checking them through the live loop (:mod:`~control.suite.runner`), table/JSON
(:mod:`~control.suite.report`), PNG timelines (:mod:`~control.suite.plot`) and the CLI (:mod:`~control.suite.cli`)."""
