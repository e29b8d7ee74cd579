"""squat"""
