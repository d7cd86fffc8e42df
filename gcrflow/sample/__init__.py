"""Sample builders: initial particle assemblies (see ``gcrflow.sample.dense``)."""
