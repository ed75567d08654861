"""The benchmark (``nistbench eval``): its configuration (``config``), the protocols' splits (``splits``), the plan
of cells (``plan``), one cell (``cells``), the harness (``evaluate``), the tables and plots (``report``,
``render``), the data-efficiency curve (``efficiency``) and the CI regression (``regression``)."""
