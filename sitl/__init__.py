"""sitl"""
