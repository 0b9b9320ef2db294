"""neuroevo: gradient-free neuroevolution in PyTorch, after "A Modified Genetic Algorithm for
Neurocontrollers" (MGA: fitness capping, adaptive mutation probability, elitism)."""
from neuroevo.asaga import ASAGAOptimizer
from neuroevo.cmaes import CMAESOptimizer
from neuroevo.controllers import BatchedMLP, bipolar_sigmoid
from neuroevo.genetic import GenerationStats, GeneticOptimizer
from neuroevo.genomes import BinaryEncoding, BinaryField, binary_population, real_population
from neuroevo.mga import MGAOptimizer
from neuroevo.modules import load_individual, module_population, population_forward
from neuroevo.random_search import RandomSearchOptimizer
from neuroevo.sga import SGAOptimizer

__all__ = [
    "ASAGAOptimizer", "BatchedMLP", "BinaryEncoding", "BinaryField", "CMAESOptimizer",
    "GenerationStats", "GeneticOptimizer", "MGAOptimizer", "RandomSearchOptimizer", "SGAOptimizer",
    "binary_population", "bipolar_sigmoid", "load_individual", "module_population", "population_forward", "real_population",
]
