"""cathsense.experiments"""
