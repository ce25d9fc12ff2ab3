"""fmu_plant"""
