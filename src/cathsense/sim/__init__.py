"""cathsense.sim"""
