"""The studies behind the results page's parts and the benchmarks: each measures and returns numbers (and draws
a figure where it has one); rendering them is the parts' (:mod:`lab.parts`)."""
