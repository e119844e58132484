"""The paper's study: profiles and factors, the protocol (train, evaluate, summarize), statistics, the report and
its figures. The top layer: imports any other."""
