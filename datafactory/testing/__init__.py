"""What the tests and the benchmarks check the shipping code against (:mod:`.reference`);
nothing in the factory or the flights imports it."""
